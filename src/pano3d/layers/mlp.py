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
        return self.fc2(self.act(self.fc1(x)))
