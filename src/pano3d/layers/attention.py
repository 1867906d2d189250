"""Multi-head self-attention with fused qkv, optional q/k LayerNorm and optional 2D RoPE.

Key names follow timm / CroCo / DINOv2 (`qkv`, `proj`, `q_norm`, `k_norm`), so official
checkpoints load without renaming. The qkv projection is laid out `[q | k | v]` with heads
contiguous inside each. Attention runs through `F.scaled_dot_product_attention`.

Under autocast the q/k LayerNorms return float32 while v is in the autocast dtype; q and k are cast
back to v's dtype after the norm (as the official Pi3 does), so RoPE and SDPA run in one low
precision dtype (a no-op in float32).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.rope2d import RoPE2D


class SelfAttention(nn.Module):
    """x (B, T, D) [, pos (B, T, 2)] -> (B, T, D)."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        qkv_bias: bool = True,
        qk_norm: bool = False,
        qk_norm_eps: float = 1e-5,
        rope: RoPE2D | None = None,
    ) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.q_norm = nn.LayerNorm(self.head_dim, eps=qk_norm_eps) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(self.head_dim, eps=qk_norm_eps) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(
        self, x: torch.Tensor, pos: torch.Tensor | None = None, attn_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        B, T, D = x.shape
        qkv = self.qkv(x).reshape(B, T, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)  # each (B, heads, T, head_dim)
        q, k = self.q_norm(q), self.k_norm(k)
        if q.dtype != v.dtype:
            q, k = q.to(v.dtype), k.to(v.dtype)
        if self.rope is not None and pos is not None:
            q = self.rope(q, pos)
            k = self.rope(k, pos)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.proj(out.transpose(1, 2).reshape(B, T, D))
