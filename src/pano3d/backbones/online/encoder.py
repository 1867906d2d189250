"""CroCo / DUSt3R ViT encoder of the online backbone (MUSt3R `Dust3rEncoder`).

    Conv2d(3, D, patch, stride patch) -> row-major tokens, (y, x) patch positions
    -> depth x [x += attn(norm1 x) with 2D RoPE on q, k; x += mlp(norm2 x)] -> norm_enc

State-dict keys equal the official encoder's: `patch_embed.proj.*`, `blocks_enc.{i}.*`,
`norm_enc.*`. Input images are normalised to [-1, 1] (DUSt3R `ImgNorm`).
"""

from __future__ import annotations

import torch
from torch import nn

from pano3d.layers.precision import float_stream
from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.transformer_block import TransformerBlock

NORM_EPS = 1e-6


class _PatchEmbed(nn.Module):
    """images (B, 3, H, W) -> tokens (B, h*w, D), pos (B, h*w, 2) int64 (y, x)."""

    def __init__(self, patch_size: int, dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)
        self._positions: dict[tuple, torch.Tensor] = {}

    def positions(self, h: int, w: int, device) -> torch.Tensor:
        key = (h, w, device)
        pos = self._positions.get(key)
        if pos is None:
            pos = torch.cartesian_prod(torch.arange(h, device=device), torch.arange(w, device=device))
            self._positions[key] = pos
        return pos

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, _, H, W = images.shape
        p = self.patch_size
        if H % p or W % p:
            raise ValueError(f"image size {H}x{W} is not a multiple of the patch size {p}")
        x = self.proj(images)
        h, w = x.shape[-2:]
        pos = self.positions(h, w, images.device).unsqueeze(0).expand(B, -1, -1)
        # contiguous: a transposed view would be inherited by every residual add (TensorIterator
        # keeps the first input's strides) and copied again by each of the 2 * depth LayerNorms.
        # float() under autocast: the residual stream stays float32 (the matmuls still run in
        # bf16); rounding the stream to bf16 after every block doubles the error of the outputs.
        return float_stream(x.flatten(2).transpose(1, 2)).contiguous(), pos


class CroCoEncoder(nn.Module):
    """Normalised images (B, 3, H, W) in [-1, 1] -> tokens (B, T, D), pos (B, T, 2) int64 (y, x)."""

    def __init__(
        self, patch_size: int, dim: int, depth: int, num_heads: int, mlp_ratio: float, rope: RoPE2D
    ) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.embed_dim = dim
        self.patch_embed = _PatchEmbed(patch_size, dim)
        self.blocks_enc = nn.ModuleList(
            TransformerBlock(dim, num_heads, mlp_ratio=mlp_ratio, qkv_bias=True, rope=rope, norm_eps=NORM_EPS)
            for _ in range(depth)
        )
        self.norm_enc = nn.LayerNorm(dim, eps=NORM_EPS)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, pos = self.patch_embed(images)
        for block in self.blocks_enc:
            x = block(x, pos)
        return self.norm_enc(x), pos
