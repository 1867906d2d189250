"""Gradient scaling: identity in the forward pass, gradient multiplied by a constant backward.

Pano3D applies it to the decoder features F_i where they enter the feature bridge, so the
segmentation loss reaches the geometry decoder with its gradient scaled by gamma (0.1 in the
paper) while gradients of the geometry loss, which do not pass through the bridge, are untouched.
"""

from __future__ import annotations

import torch


class _ScaleGradient(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, gamma: float) -> torch.Tensor:
        ctx.gamma = gamma
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor) -> tuple[torch.Tensor, None]:
        return grad_output * ctx.gamma, None


def scale_gradient(x: torch.Tensor, gamma: float) -> torch.Tensor:
    """Return `x` unchanged (any shape); its gradient is multiplied by `gamma` on the way back.

    gamma = 1 is a no-op and gamma = 0 blocks the gradient like `detach()`.
    """
    if gamma == 1.0 or not x.requires_grad:
        return x
    return _ScaleGradient.apply(x, float(gamma))
