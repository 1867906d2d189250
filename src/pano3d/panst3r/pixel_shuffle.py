"""PanSt3R v1 upscaler: GELU MLPs + pixel shuffle (official `PixelShuffleUpscaler`).

    tokens (B, h*w, C_in) ->  f16  = proj_16(tokens)                      (B, fp[0], h, w)
                              f8   = shuffle2(proj_8(tokens))             (B, fp[1], 2h, 2w)
                              f4   = shuffle2(proj_4(f8 pixels))          (B, fp[2], 4h, 4w)
                              f2   = shuffle2(proj_2(f4 pixels))          (B, fp[3], 8h, 8w)

f16 is the mask transformer's memory, f2 (stride 2) the mask features. Every MLP has a hidden
width of `hidden_dim_factor` x its input. Keys: `proj_{16,8,4,2}.fc{1,2}.*`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.mlp import Mlp


def _grid(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(B, h*w, C) -> (B, C, h, w)."""
    return x.transpose(-1, -2).reshape(x.shape[0], -1, h, w)


class PixelShuffleUpscaler(nn.Module):
    def __init__(self, input_dim: int, fp_dim: list[int], hidden_dim_factor: float = 4.0) -> None:
        super().__init__()

        def mlp(a: int, b: int) -> Mlp:
            return Mlp(a, int(hidden_dim_factor * a), b)

        self.proj_8 = mlp(input_dim, fp_dim[1] * 4)
        self.proj_4 = mlp(fp_dim[1], fp_dim[2] * 4)
        self.proj_2 = mlp(fp_dim[2], fp_dim[3] * 4)
        self.proj_16 = mlp(input_dim, fp_dim[0])

    def forward(
        self,
        tokens: torch.Tensor,
        image: torch.Tensor | None,
        grid: tuple[int, int],
        with_memory: bool = True,
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """tokens (B, h*w, C_in) on the (h, w) grid (image unused) -> (f16, None unless
        `with_memory`; mask features)."""
        h, w = grid
        f8 = F.pixel_shuffle(_grid(self.proj_8(tokens), h, w), 2)
        f4 = F.pixel_shuffle(_grid(self.proj_4(f8.flatten(2).transpose(1, 2)), 2 * h, 2 * w), 2)
        f2 = F.pixel_shuffle(_grid(self.proj_2(f4.flatten(2).transpose(1, 2)), 4 * h, 4 * w), 2)
        return (_grid(self.proj_16(tokens), h, w) if with_memory else None), f2
