"""DINOv2-style ViT encoder with register tokens (the encoder of Pi3).

Tokens are laid out `[cls, registers..., patches...]`; the learned position embedding covers a
square `pos_embed_grid` patch grid (37 x 37 for 518 px) and is resized bicubically with antialias,
in fp32, to the input's patch grid. As in the official DINOv2 code the resize is skipped only when
the input grid is that exact square. Only the normalised patch tokens are returned.

Key names follow DINOv2 (`patch_embed.proj`, `cls_token`, `pos_embed`, `register_tokens`,
`blocks.{i}.*`, `norm`), so official checkpoints load unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.transformer_block import TransformerBlock, run_block


class PatchEmbed(nn.Module):
    """images (B, 3, H, W) -> patch tokens (B, h*w, D) with h = H / p, w = W / p (row-major)."""

    def __init__(self, patch_size: int, embed_dim: int, in_chans: int = 3) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.proj(images).flatten(2).transpose(1, 2)


class DinoV2Encoder(nn.Module):
    """Normalised images (B, 3, H, W), H and W multiples of `patch_size` -> patch tokens (B, h*w, D)."""

    def __init__(
        self,
        embed_dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        patch_size: int = 14,
        pos_embed_grid: int = 37,
        num_register_tokens: int = 4,
        layer_scale_init: float | None = 1.0,
    ) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.pos_embed_grid = pos_embed_grid
        self.num_register_tokens = num_register_tokens
        self.patch_embed = PatchEmbed(patch_size, embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + pos_embed_grid**2, embed_dim))
        self.register_tokens = (
            nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim)) if num_register_tokens else None
        )
        self.blocks = nn.ModuleList(
            TransformerBlock(embed_dim, num_heads, mlp_ratio, layer_scale_init=layer_scale_init)
            for _ in range(depth)
        )
        self.norm = nn.LayerNorm(embed_dim, eps=1e-6)
        self.gradient_checkpointing = False

    def position_embedding(self, grid_h: int, grid_w: int, dtype: torch.dtype) -> torch.Tensor:
        """(1, 1 + grid_h * grid_w, D): cls position followed by the resized patch grid."""
        if grid_h == grid_w == self.pos_embed_grid:
            return self.pos_embed.to(dtype)
        pos_embed = self.pos_embed.float()
        side = self.pos_embed_grid
        patch_grid = pos_embed[:, 1:].reshape(1, side, side, -1).permute(0, 3, 1, 2)
        patch_grid = F.interpolate(patch_grid, size=(grid_h, grid_w), mode="bicubic", antialias=True)
        patch_pos = patch_grid.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, -1)
        return torch.cat((pos_embed[:, :1], patch_pos), dim=1).to(dtype)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        _, _, H, W = images.shape
        if H % self.patch_size or W % self.patch_size:
            raise ValueError(f"image size {H}x{W} is not a multiple of the patch size {self.patch_size}")
        patches = self.patch_embed(images)
        batch = patches.shape[0]
        x = torch.cat((self.cls_token.expand(batch, -1, -1).to(patches.dtype), patches), dim=1)
        x = x + self.position_embedding(H // self.patch_size, W // self.patch_size, x.dtype)
        if self.register_tokens is not None:
            registers = self.register_tokens.expand(batch, -1, -1).to(x.dtype)
            x = torch.cat((x[:, :1], registers, x[:, 1:]), dim=1)
        for block in self.blocks:
            x = run_block(block, x, checkpointed=self.gradient_checkpointing and self.training)
        return self.norm(x)[:, 1 + self.num_register_tokens :]
