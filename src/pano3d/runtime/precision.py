"""bf16 autocast: detect support with a tiny probe and fall back to fp32 cleanly.

CUDA: bf16 when `torch.cuda.is_bf16_supported()`. CPU: a 4×4 matmul under
`torch.autocast("cpu", dtype=torch.bfloat16)` must run, give a bf16 result and finite values.
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from typing import Literal

import torch

from pano3d.errors import UserError


def probe_bf16(device: torch.device) -> bool:
    """True when bf16 autocast works on `device`; never raises."""
    try:
        if device.type == "cuda":
            if not torch.cuda.is_bf16_supported():
                return False
        a = torch.ones(4, 4, device=device)
        with torch.autocast(device.type, dtype=torch.bfloat16):
            out = a @ a
        return out.dtype == torch.bfloat16 and bool(torch.isfinite(out.float()).all())
    except Exception:  # any failure (unsupported op, old CPU, missing kernel) means "no"
        return False


@dataclass
class Precision:
    """The resolved precision of a run: `dtype` is None for fp32."""

    device_type: str
    dtype: torch.dtype | None

    @property
    def name(self) -> str:
        return "bf16" if self.dtype is torch.bfloat16 else "fp32"

    def autocast(self) -> contextlib.AbstractContextManager:
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)


def resolve_precision(requested: Literal["auto", "bf16", "fp32"], device: torch.device) -> Precision:
    """`auto`: bf16 when the probe succeeds, else fp32 (with a warning if bf16 was not asked for).

    `bf16` on a device without support falls back to fp32 with a warning rather than failing.
    """
    if requested == "fp32":
        return Precision(device.type, None)
    if requested not in ("auto", "bf16"):
        raise UserError(f"config key 'precision': {requested!r}; allowed values: 'auto', 'bf16', 'fp32'")
    if probe_bf16(device):
        return Precision(device.type, torch.bfloat16)
    if requested == "bf16":
        warnings.warn(f"bf16 autocast is not supported on {device}; using fp32", stacklevel=2)
    return Precision(device.type, None)
