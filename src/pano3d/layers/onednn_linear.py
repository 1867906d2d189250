"""CPU inference linears through oneDNN instead of MKL, optionally with weights reordered once.

Why: torch's float32 `F.linear` on CPU calls MKL's sgemm, which on the AMD EPYC (Zen 4) machines
this project runs on reaches ~150 GFLOP/s on ViT-L shapes, while oneDNN's matmul on the same
tensors reaches ~185-205 GFLOP/s, and ~195-215 with the weight reordered ahead of time
(1960 rows, 2 threads; `benchmarks/matmul_peak.py`, benchmarks/NOTES.md §8). bf16 `F.linear`
already runs on oneDNN; there only the reordered ("prepacked") copy helps, by outliving the
autocast region where autocast re-casts every weight on each entry.

The oneDNN path is taken only where it computes the same function as `F.linear`: CPU tensors,
grad disabled (`no_grad` / `inference_mode`), float32 compute, or bfloat16 compute (under CPU
bf16 autocast, or bf16 weights and inputs) when prepacked. Everything else (training, CUDA,
float16, float64, tracing by `torch.compile`, a torch build without the oneDNN ops) runs the
plain `F.linear`. A prepacked copy is rebuilt when its weight or bias changes (version counter
or storage), e.g. after an optimizer step or `load_state_dict`.

Prepacking costs one extra copy of each weight per compute dtype (float32: +4 bytes per
parameter, bf16: +2) for as long as the module lives or until `clear_prepacked`, and ~1-3 ns
per weight element once; measured, it pays off under bf16 only (`onednn_inference`). Set
`PANO3D_ONEDNN_LINEAR=0` to turn all of this off.
"""

from __future__ import annotations

import contextlib
import functools
import os
import weakref
from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import nn

_COMPUTE_DTYPES = (torch.float32, torch.bfloat16)
# module -> {compute dtype: (staleness key, reordered weight, bias in the compute dtype)}
_PREPACKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _ops_available() -> bool:
    ops = getattr(torch.ops, "mkldnn", None)
    return (
        torch.backends.mkldnn.is_available()
        and hasattr(ops, "_reorder_linear_weight")
        and hasattr(ops, "_linear_pointwise")
    )


def _onednn_matmul(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """x (..., in) @ weight.T + bias; `weight` is (out, in) dense or a reordered oneDNN tensor."""
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "none", [], "")


@functools.cache
def onednn_linear_supported(dtype: torch.dtype = torch.float32) -> bool:
    """Whether oneDNN linears (dense and reordered weights) run here in `dtype` and match `F.linear`."""
    if os.environ.get("PANO3D_ONEDNN_LINEAR", "1") == "0" or dtype not in _COMPUTE_DTYPES:
        return False
    if not _ops_available():
        return False
    try:
        generator = torch.Generator().manual_seed(0)
        x = torch.randn(5, 3, 24, generator=generator).to(dtype)
        w = torch.randn(16, 24, generator=generator).to(dtype)
        b = torch.randn(16, generator=generator).to(dtype)
        tolerance = 1e-4 if dtype is torch.float32 else 3e-2
        with torch.no_grad():
            want = F.linear(x, w, b)
            for weight in (w, torch.ops.mkldnn._reorder_linear_weight(w, None)):
                got = _onednn_matmul(x, weight, b)
                if got.dtype != dtype or got.shape != want.shape:
                    return False
                if not torch.allclose(got, want, rtol=tolerance, atol=tolerance):
                    return False
        return True
    except Exception:  # an op missing or failing on this build / CPU means "not supported"
        return False


def _compute_dtype(x: torch.Tensor, weight: torch.Tensor) -> torch.dtype | None:
    """The dtype `F.linear` would compute in here, when the oneDNN path may apply; else None."""
    if x.device.type != "cpu" or weight.device.type != "cpu" or torch.is_grad_enabled():
        return None
    if x.dim() < 2 or x.numel() == 0 or not weight.is_contiguous() or torch.compiler.is_compiling():
        return None
    if torch.is_autocast_enabled("cpu"):
        dtype = torch.get_autocast_dtype("cpu")
        eligible = x.dtype in _COMPUTE_DTYPES and weight.dtype in _COMPUTE_DTYPES
    else:
        dtype = x.dtype
        eligible = weight.dtype == dtype
    return dtype if eligible and dtype in _COMPUTE_DTYPES and onednn_linear_supported(dtype) else None


def _staleness_key(tensor: torch.Tensor | None) -> tuple | None:
    return None if tensor is None else (tensor.data_ptr(), tensor._version, tensor.dtype)


class OneDNNLinear(nn.Linear):
    """`nn.Linear` (same parameters and state_dict keys) with the oneDNN CPU inference path."""

    prepack: bool = False  # set per layer by `use_onednn_linears`

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_features) -> (..., out_features)."""
        dtype = _compute_dtype(x, self.weight)
        if dtype is not None and self.prepack:
            weight, bias = self._prepacked(dtype)
            return _onednn_matmul(x.to(dtype), weight, bias)
        if dtype is torch.float32:
            return _onednn_matmul(x, self.weight, self.bias)
        return F.linear(x, self.weight, self.bias)  # bf16 F.linear already runs on oneDNN

    def _prepacked(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor | None]:
        key = (_staleness_key(self.weight), _staleness_key(self.bias))
        per_dtype = _PREPACKED.setdefault(self, {})
        entry = per_dtype.get(dtype)
        if entry is None or entry[0] != key:
            weight = self.weight.detach().to(dtype)
            bias = None if self.bias is None else self.bias.detach().to(dtype)
            entry = (key, torch.ops.mkldnn._reorder_linear_weight(weight, None), bias)
            per_dtype[dtype] = entry
        return entry[1], entry[2]


def use_onednn_linears(module: nn.Module, prepack: bool = False) -> int:
    """Turn every plain `nn.Linear` inside `module` into a `OneDNNLinear`, in place.

    Parameters, state_dict keys and training behaviour are unchanged; only CPU inference takes
    the oneDNN path. `prepack`: keep a reordered copy of each weight (see the module docstring).
    Returns how many layers use the oneDNN path (0 where oneDNN is unavailable).
    """
    if not onednn_linear_supported(torch.float32):
        return 0
    count = 0
    for child in module.modules():
        if type(child) in (nn.Linear, OneDNNLinear):
            child.__class__ = OneDNNLinear
            child.prepack = prepack
            if not prepack:
                _PREPACKED.pop(child, None)
            count += 1
    return count


@contextlib.contextmanager
def onednn_inference(
    module: nn.Module, device: torch.device, compute_dtype: torch.dtype | None
) -> Iterator[None]:
    """For an inference run of `module` on `device`: oneDNN linears on CPU, weights prepacked under
    bf16 (4-13 % faster there; speed-neutral in fp32, where it would only add a copy of the weights:
    benchmarks/prepack_speed.py), the prepacked copies dropped when the run ends."""
    if device.type == "cpu":
        use_onednn_linears(module, prepack=compute_dtype is torch.bfloat16)
    try:
        yield
    finally:
        clear_prepacked(module)


def clear_prepacked(module: nn.Module) -> None:
    """Drop the reordered weight copies held for the layers of `module` (rebuilt on next use)."""
    for child in module.modules():
        _PREPACKED.pop(child, None)


def restore_linears(module: nn.Module) -> int:
    """Undo `use_onednn_linears`: back to plain `nn.Linear`, copies dropped. Returns the count."""
    clear_prepacked(module)
    count = 0
    for child in module.modules():
        if type(child) is OneDNNLinear:
            child.__class__ = nn.Linear
            child.__dict__.pop("prepack", None)
            count += 1
    return count
