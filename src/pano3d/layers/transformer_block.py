"""Pre-norm transformer block (DINOv2 `Block` / Pi3 `BlockRope` layout).

    x = x + ls1(attn(norm1(x), pos))
    x = x + ls2(mlp(norm2(x)))

Key names: `norm1`, `attn.{qkv,proj,q_norm,k_norm}`, `ls1.gamma`, `norm2`, `mlp.{fc1,fc2}`,
`ls2.gamma`. Without a LayerScale init the `ls*` entries are identities and have no keys.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from pano3d.layers.attention import SelfAttention
from pano3d.layers.layer_scale import LayerScale
from pano3d.layers.mlp import Mlp
from pano3d.layers.rope2d import RoPE2D


class TransformerBlock(nn.Module):
    """x (B, T, D) [, pos (B, T, 2) int64 (y, x)] -> (B, T, D).

    layer_scale_init: LayerScale init value, or None for no LayerScale.
    qk_norm:          LayerNorm over the head dim of q and k (eps `qk_norm_eps`) before RoPE.
    rope:             2D RoPE applied to q and k when `pos` is given (shared module, cached tables).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        qk_norm: bool = False,
        qk_norm_eps: float = 1e-5,
        layer_scale_init: float | None = None,
        rope: RoPE2D | None = None,
        norm_eps: float = 1e-6,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = SelfAttention(
            dim, num_heads, qkv_bias=qkv_bias, qk_norm=qk_norm, qk_norm_eps=qk_norm_eps, rope=rope
        )
        self.ls1 = LayerScale(dim, layer_scale_init) if layer_scale_init else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim, layer_scale_init) if layer_scale_init else nn.Identity()

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), pos))
        return x + self.ls2(self.mlp(self.norm2(x)))


def run_block(block: nn.Module, x: torch.Tensor, pos=None, checkpointed: bool = False) -> torch.Tensor:
    """`block(x, pos)`, recomputed in the backward pass instead of storing activations when
    `checkpointed` and gradients are being recorded (trades compute for memory in training)."""
    if checkpointed and torch.is_grad_enabled():
        return checkpoint(block, x, pos, use_reentrant=False)
    return block(x, pos)
