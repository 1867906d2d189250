"""DINOv2 in the Hugging Face `Dinov2Model` layout (plain model, no registers), and PanSt3R's branch.

State-dict keys are those of `transformers.Dinov2Model` as transformers 4.x writes them
(`embeddings.{cls_token,mask_token,position_embeddings,patch_embeddings.projection.*}`,
`encoder.layer.{i}.{norm1,attention.attention.{query,key,value},attention.output.dense,
layer_scale1.lambda1,norm2,mlp.fc1,mlp.fc2,layer_scale2.lambda1}`, `layernorm`). transformers 5.x
spells the attention `attention.{q_proj,k_proj,v_proj,o_proj}`; `canonical_dinov2_keys` maps
either spelling to this one (shapes and order are identical).

Numerics follow transformers: the 37 x 37 position grid is resized bicubically (align_corners
False, no antialias) in float32 unless the token grid is that square; attention through
scaled_dot_product_attention; exact GELU; LayerScale; final LayerNorm (`last_hidden_state`).
"""

from __future__ import annotations

import re

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.panst3r.config import Dinov2Config

# transformers 5.x attention names -> 4.x names (the ones this module uses)
_V5_TO_V4 = {
    "attention.q_proj.": "attention.attention.query.",
    "attention.k_proj.": "attention.attention.key.",
    "attention.v_proj.": "attention.attention.value.",
    "attention.o_proj.": "attention.output.dense.",
}
_V5_PATTERN = re.compile(r"(encoder\.layer\.\d+\.)(attention\.(?:q_proj|k_proj|v_proj|o_proj)\.)")

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def canonical_dinov2_keys(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename transformers-5.x DINOv2 attention keys to the 4.x spelling; other keys unchanged."""
    out = {}
    for key, value in state.items():
        match = _V5_PATTERN.search(key)
        if match:
            key = key[: match.start(2)] + _V5_TO_V4[match.group(2)] + key[match.end(2) :]
        out[key] = value
    return out


class _Embeddings(nn.Module):
    def __init__(self, cfg: Dinov2Config) -> None:
        super().__init__()
        d = cfg.hidden_size
        self.grid = cfg.pos_grid
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.mask_token = nn.Parameter(torch.zeros(1, d))  # unused at inference, kept for the keys
        self.position_embeddings = nn.Parameter(torch.zeros(1, self.grid**2 + 1, d))
        self.patch_embeddings = nn.Module()
        self.patch_embeddings.projection = nn.Conv2d(3, d, cfg.patch_size, stride=cfg.patch_size)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """pixels (B, 3, H, W) -> (B, 1 + h*w, D)."""
        proj = self.patch_embeddings.projection
        x = proj(pixels.to(proj.weight.dtype))
        h, w = x.shape[-2:]
        x = x.flatten(2).transpose(1, 2)
        x = torch.cat((self.cls_token.expand(x.shape[0], -1, -1), x), dim=1)
        return x + self.positions(h, w)

    def positions(self, h: int, w: int) -> torch.Tensor:
        pos = self.position_embeddings
        if h == w == self.grid:
            return pos
        d = pos.shape[-1]
        grid = pos[:, 1:].reshape(1, self.grid, self.grid, d).permute(0, 3, 1, 2)
        grid = F.interpolate(grid.float(), size=(h, w), mode="bicubic", align_corners=False).to(pos.dtype)
        return torch.cat((pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, h * w, d)), dim=1)


class _Attention(nn.Module):
    def __init__(self, cfg: Dinov2Config) -> None:
        super().__init__()
        d = cfg.hidden_size
        self.heads = cfg.num_attention_heads
        self.attention = nn.Module()
        for name in ("query", "key", "value"):
            setattr(self.attention, name, nn.Linear(d, d, bias=cfg.qkv_bias))
        self.output = nn.Module()
        self.output.dense = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, D = x.shape

        def split(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(B, T, self.heads, D // self.heads).transpose(1, 2)

        a = self.attention
        out = F.scaled_dot_product_attention(split(a.query(x)), split(a.key(x)), split(a.value(x)))
        return self.output.dense(out.transpose(1, 2).reshape(B, T, D))


class _LayerScale(nn.Module):
    def __init__(self, dim: int, value: float) -> None:
        super().__init__()
        self.lambda1 = nn.Parameter(torch.full((dim,), float(value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.lambda1


class _Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class _Layer(nn.Module):
    def __init__(self, cfg: Dinov2Config) -> None:
        super().__init__()
        d, eps = cfg.hidden_size, cfg.layer_norm_eps
        self.norm1 = nn.LayerNorm(d, eps=eps)
        self.attention = _Attention(cfg)
        self.layer_scale1 = _LayerScale(d, cfg.layerscale_value)
        self.norm2 = nn.LayerNorm(d, eps=eps)
        self.mlp = _Mlp(d, int(d * cfg.mlp_ratio))
        self.layer_scale2 = _LayerScale(d, cfg.layerscale_value)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.layer_scale1(self.attention(self.norm1(x)))
        return x + self.layer_scale2(self.mlp(self.norm2(x)))


class Dinov2Model(nn.Module):
    """pixels (B, 3, H, W), ImageNet-normalised, H and W multiples of 14 -> last_hidden_state
    (B, 1 + (H/14)*(W/14), D) (CLS first, then the patch grid row-major)."""

    def __init__(self, cfg: Dinov2Config) -> None:
        super().__init__()
        cfg.validate()
        self.config = cfg
        self.embeddings = _Embeddings(cfg)
        self.encoder = nn.Module()
        self.encoder.layer = nn.ModuleList(_Layer(cfg) for _ in range(cfg.num_hidden_layers))
        self.layernorm = nn.LayerNorm(cfg.hidden_size, eps=cfg.layer_norm_eps)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.embeddings(pixels)
        for layer in self.encoder.layer:
            x = layer(x)
        return self.layernorm(x)


class DinoBranch(nn.Module):
    """PanSt3R's DINOv2 branch (official `DinoV2Encoder`). State dict: `dinov2.*`.

    images (B, 3, H, W) in [-1, 1], one shape per call, H and W multiples of `output_stride`
    -> tokens (B, (H/16)*(W/16), D) on the 16-px token grid.

    The image is mapped to [0, 1], ImageNet-normalised and resized bilinearly to
    (H/16*14, W/16*14). Portrait images (H > W) go through DINOv2 transposed, as in the official
    code; `native_order=True` transposes the resulting tokens back to the native row-major grid
    (the order of the MUSt3R tokens), the official order is the transposed grid's.
    """

    def __init__(self, cfg: Dinov2Config, output_stride: int = 16) -> None:
        super().__init__()
        self.dinov2 = Dinov2Model(cfg)
        self.output_stride = output_stride
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def embed_dim(self) -> int:
        return self.dinov2.config.hidden_size

    def forward(self, images: torch.Tensor, native_order: bool = False) -> torch.Tensor:
        x = ((images * 0.5 + 0.5) - self.mean) / self.std
        H, W = x.shape[-2:]
        p = self.dinov2.config.patch_size
        x = F.interpolate(x, size=(H // self.output_stride * p, W // self.output_stride * p), mode="bilinear")
        portrait = H > W
        tokens = self.dinov2(x.transpose(2, 3) if portrait else x)[:, 1:]
        if portrait and native_order:
            h, w = H // self.output_stride, W // self.output_stride
            tokens = tokens.reshape(tokens.shape[0], w, h, -1).transpose(1, 2).reshape(tokens.shape)
        return tokens
