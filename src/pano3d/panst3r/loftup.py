"""PanSt3R v2 upscaler (official `LoftUpUpscaler`, after LoftUp): pixels cross-attend to tokens.

* memory feature: 1x1 conv of the token grid (`patch_embed`), (B, C_in, h, w).
* high-res branch: the [-1, 1] guidance image (transposed when H > W, as official) downscaled
  bilinearly by `output_stride`, per-channel min-max scaled over the batch (minus 0.5); Fourier
  features of [pixel grid in [-1, 1] | RGB] with n_freqs frequencies exp(linspace(-2, 10)) and
  learned phases (sin, cos, plus the raw RGB: 2*5*n_freqs + 3 channels); GroupNorm(1) ->
  conv3x3 -> GroupNorm(8) -> ReLU -> conv3x3 -> GroupNorm(8) -> ReLU to `dim` channels.
* low-res branch: tokens ++ 5-frequency sine features of the token grid -> Linear + LayerNorm.
* `num_layers` cross-attention-only blocks (pixels query tokens, no positional encoding, MLP
  ratio 1, LayerNorm on the keys), final LayerNorm -> mask features (B, dim, H/s, W/s).

Learned phase tensors `biases` (2, channels, freqs) are reshaped (not transposed) to
(freqs, channels), as in the official code. Mask features come back in the native layout for
portrait views (the guidance transposition is undone here; the official wrapper does the same).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.mlp import Mlp
from pano3d.panst3r.pixel_shuffle import _grid


def _min_max_scale(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> per channel (over the whole batch) scaled to [-0.5, 0.5]."""
    flat = x.transpose(0, 1).reshape(x.shape[1], -1)
    low = flat.min(dim=-1).values.view(1, -1, 1, 1)
    span = flat.max(dim=-1).values.view(1, -1, 1, 1) - low
    return (x - low) / span.clamp_min(1e-4) - 0.5


class FourierFeatures(nn.Module):
    """(B, c, h, w) -> sin / cos features of [grid (2) | colour (3 if color)] at n_freqs frequencies."""

    def __init__(self, color: bool, n_freqs: int) -> None:
        super().__init__()
        self.color = color
        self.n_freqs = n_freqs
        self.channels = 5 if color else 2
        self.biases = nn.Parameter(torch.zeros(2, self.channels, n_freqs))

    @property
    def out_dim(self) -> int:
        return 2 * self.channels * self.n_freqs + (3 if self.color else 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        gy, gx = torch.meshgrid(
            torch.linspace(-1, 1, h, device=x.device),
            torch.linspace(-1, 1, w, device=x.device),
            indexing="ij",
        )
        feats = torch.stack((gy, gx))[None].expand(b, 2, h, w)
        if self.color:
            feats = torch.cat((feats, x), dim=1)
        freqs = torch.exp(torch.linspace(-2, 10, self.n_freqs, device=x.device)).view(1, -1, 1, 1, 1)
        feats = feats[:, None] * freqs
        phase = self.biases.reshape(2, 1, self.n_freqs, self.channels, 1, 1)
        sin = (feats + phase[0]).reshape(b, -1, h, w).sin()
        cos = (feats + phase[1]).reshape(b, -1, h, w).cos()
        return torch.cat((sin, cos, x) if self.color else (sin, cos), dim=1)


class _CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.projq = nn.Linear(dim, dim, bias=False)
        self.projk = nn.Linear(dim, dim, bias=False)
        self.projv = nn.Linear(dim, dim, bias=False)
        self.proj = nn.Linear(dim, dim)

    def forward(self, query: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        B, Nq, D = query.shape

        def split(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(B, t.shape[1], self.heads, D // self.heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(
            split(self.projq(query)), split(self.projk(memory)), split(self.projv(memory))
        )
        return self.proj(out.transpose(1, 2).reshape(B, Nq, D))


def _residual(x: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """x + delta; without autograd in place (x is a block's own pixel tensor, ~19 M floats per view
    at 384 x 512: a fresh one per sum costs its page faults)."""
    return x + delta if torch.is_grad_enabled() else x.add_(delta)


class _CrossOnlyBlock(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.cross_attn = _CrossAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, dim)
        self.norm_y = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x (B, H*W, dim) pixels, y (B, h*w, dim) tokens -> (B, H*W, dim)."""
        x = _residual(x, self.cross_attn(self.norm2(x), self.norm_y(y)))
        return _residual(x, self.mlp(self.norm3(x)))


class LoftUpUpscaler(nn.Module):
    def __init__(
        self,
        input_dim: int,
        dim: int,
        output_stride: int = 2,
        n_freqs: int = 20,
        num_heads: int = 4,
        num_layers: int = 2,
    ) -> None:
        super().__init__()
        self.output_stride = output_stride
        self.patch_embed = nn.Conv2d(input_dim, input_dim, kernel_size=1)
        self.lr_pe = FourierFeatures(color=False, n_freqs=5)
        self.lr_input_proj = nn.Sequential(nn.Linear(input_dim + self.lr_pe.out_dim, dim), nn.LayerNorm(dim))
        self.fourier_feat = nn.Sequential(nn.Identity(), FourierFeatures(color=True, n_freqs=n_freqs))
        start = self.fourier_feat[1].out_dim
        self.first_conv = nn.Sequential(
            nn.GroupNorm(1, start),
            nn.Conv2d(start, dim, 3, padding=1),
            nn.GroupNorm(8, dim),
            nn.ReLU(),
            nn.Conv2d(dim, dim, 3, padding=1),
            nn.GroupNorm(8, dim),
            nn.ReLU(),
        )
        self.ca_transformer_blocks = nn.ModuleList(_CrossOnlyBlock(dim, num_heads) for _ in range(num_layers))
        self.ca_transformer_norm = nn.LayerNorm(dim)

    def forward(
        self, tokens: torch.Tensor, image: torch.Tensor, grid: tuple[int, int], with_memory: bool = True
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """tokens (B, h*w, C_in) on the native (h, w) grid, image (B, 3, H, W) in [-1, 1]
        -> (memory feature (B, C_in, h, w), None unless `with_memory`; mask features (B, dim, H/s, W/s))."""
        lr = _grid(tokens, *grid)
        portrait = image.shape[-2] > image.shape[-1]
        guide = image.transpose(2, 3) if portrait else image
        if self.output_stride != 1:
            guide = F.interpolate(guide, scale_factor=1.0 / self.output_stride, mode="bilinear")
        x = self.first_conv(self.fourier_feat[1](_min_max_scale(guide)))
        B, C, h, w = x.shape
        x = x.flatten(2).transpose(1, 2).contiguous()  # pixel rows: the blocks add into them in place
        y = torch.cat((lr, self.lr_pe(lr)), dim=1).flatten(2).transpose(1, 2)
        y = self.lr_input_proj(y)
        for block in self.ca_transformer_blocks:
            x = block(x, y)
        x = self.ca_transformer_norm(x).transpose(1, 2).reshape(B, C, h, w)
        memory = self.patch_embed(lr) if with_memory else None
        return memory, x.transpose(2, 3) if portrait else x
