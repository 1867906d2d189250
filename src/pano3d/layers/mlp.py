"""Two-layer MLP with GELU (timm / CroCo key names `fc1`, `fc2`)."""

from __future__ import annotations

import torch
from torch import nn


class Mlp(nn.Module):
    """(..., in_dim) -> (..., out_dim) through a hidden layer of `hidden_dim` with exact GELU."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int | None = None, bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden_dim, bias=bias)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_dim, out_dim or in_dim, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hidden = self.fc1(x)
        if torch.is_grad_enabled() or torch.compiler.is_compiling() or type(self.act) is not nn.GELU:
            return self.fc2(self.act(hidden))
        # no autograd graph: GELU in place on fc1's fresh output (saves allocating and writing a
        # second hidden-size tensor: ~25 % of the GELU's time at ViT-L shapes on one core)
        return self.fc2(torch.ops.aten.gelu_(hidden, approximate=self.act.approximate))
