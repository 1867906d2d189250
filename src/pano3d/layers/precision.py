"""Keep the residual stream in float32 under autocast (the matmuls still run in the autocast dtype).

Rounding the residual stream to bf16 after every block roughly doubles the error of a deep
transformer's outputs (measured on the MUSt3R-size model: max relative error 1.5e-2 -> 7.7e-3
against float32); the cost is float32 residual adds and norms. Outside autocast (float32 runs,
or a model cast to bf16 as a whole) `float_stream` is the identity.
"""

from __future__ import annotations

import torch


def autocast_enabled(t: torch.Tensor) -> bool:
    """Whether autocast is on for `t`'s device type (False for device types autocast does not know)."""
    try:
        return torch.is_autocast_enabled(t.device.type)
    except RuntimeError:  # e.g. the meta device
        return False


def float_stream(x: torch.Tensor) -> torch.Tensor:
    """`x.float()` under autocast, else `x` unchanged."""
    return x.float() if autocast_enabled(x) and x.is_floating_point() else x
