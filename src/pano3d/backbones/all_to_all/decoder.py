"""Alternating frame / global attention decoder of the all-to-all backbone (Pi3 `decode`).

Each frame's token sequence is `[registers (shared by all frames), patches]`. Even layers attend
within each frame, odd layers attend over the tokens of all N frames at once. Nothing marks a
frame's index or a reference frame (positions are only within an image, the registers are the same
for every frame), so the output is permutation-equivariant in the frames by construction.

The subclass of `nn.ModuleList` keeps the official key names `decoder.{i}.*`.
"""

from __future__ import annotations

import functools

import torch
from torch import nn

from pano3d.layers.rope2d_positions import PositionsRoPE2D, RoPE2DPositions
from pano3d.layers.transformer_block import TransformerBlock, run_block
from pano3d.runtime.streams import in_frame_streams


def patch_positions(grid_h: int, grid_w: int, num_special: int, device: torch.device) -> torch.Tensor:
    """(num_special + grid_h * grid_w, 2) int64 RoPE positions: 0 for specials, (y+1, x+1) for patches."""
    ys = torch.arange(1, grid_h + 1, device=device)
    xs = torch.arange(1, grid_w + 1, device=device)
    patches = torch.cartesian_prod(ys, xs)
    specials = torch.zeros(num_special, 2, dtype=patches.dtype, device=device)
    return torch.cat((specials, patches), dim=0)


class AlternatingDecoder(nn.ModuleList):
    """`depth` TransformerBlocks with qk-norm, RoPE and LayerScale; even = frame, odd = global attention."""

    def __init__(
        self,
        dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float,
        layer_scale_init: float,
        rope: PositionsRoPE2D,
    ) -> None:
        super().__init__(
            TransformerBlock(
                dim, num_heads, mlp_ratio, qk_norm=True, layer_scale_init=layer_scale_init, rope=rope
            )
            for _ in range(depth)
        )
        self.gradient_checkpointing = False

    def forward(self, tokens: torch.Tensor, frame_positions: RoPE2DPositions) -> torch.Tensor:
        """tokens (B, N, T, D), positions of one frame's T tokens -> cat(last two layers) (B, N, T, 2D)."""
        B, N, T, D = tokens.shape
        frame_layout_pos = frame_positions
        global_layout_pos = frame_positions.tiled(N)
        hidden = tokens
        last_two = []
        checkpointed = self.gradient_checkpointing and self.training
        for index, block in enumerate(self):
            if index % 2 == 0:
                frames = hidden.reshape(B * N, T, D)
                if checkpointed:
                    hidden = run_block(block, frames, frame_layout_pos, checkpointed)
                else:
                    hidden = in_frame_streams(functools.partial(block, pos=frame_layout_pos), frames)
            else:
                hidden = run_block(block, hidden.reshape(B, N * T, D), global_layout_pos, checkpointed)
            if index >= len(self) - 2:
                last_two.append(hidden.reshape(B, N, T, D))
        return torch.cat(last_two, dim=-1)
