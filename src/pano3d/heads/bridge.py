"""Geometric feature bridge (MLP_sem) and pixel-shuffle upscaler (U_sem) of Pano3D.

The bridge concatenates the encoder features E_i and the decoder features F_i of every frame and
maps them with a GELU MLP to the tokens G_i that the object queries cross-attend to. The upscaler
turns G_i into mask features M_i at 4x the patch grid with two (MLP, pixel-shuffle x2) stages, so
masks are at stride 4 for patch 16 (MUSt3R) and stride 3.5 for patch 14 (Pi3).
"""

from __future__ import annotations

import torch
from torch import nn

from pano3d.heads.config import FeatureMode
from pano3d.heads.grad_scale import scale_gradient
from pano3d.layers import Mlp


def pixel_shuffle_channels_last(x: torch.Tensor, factor: int) -> torch.Tensor:
    """(..., h, w, C * f * f) -> (..., h * f, w * f, C), channel order as `torch.pixel_shuffle`."""
    *lead, h, w, channels = x.shape
    out_channels = channels // (factor * factor)
    x = x.reshape(*lead, h, w, out_channels, factor, factor)
    n = len(lead)
    # (..., h, w, C, fy, fx) -> (..., h, fy, w, fx, C)
    x = x.permute(*range(n), n, n + 3, n + 1, n + 4, n + 2)
    return x.reshape(*lead, h * factor, w * factor, out_channels)


class PixelShuffleUpscaler(nn.Module):
    """(B, N, h, w, in_dim) -> (B, N, 4h, 4w, out_dim): two stages of MLP then pixel-shuffle x2."""

    def __init__(self, in_dim: int, out_dim: int, num_stages: int = 2) -> None:
        super().__init__()
        dims = [in_dim] + [out_dim] * num_stages
        self.stages = nn.ModuleList(Mlp(dims[i], dims[i], 4 * dims[i + 1]) for i in range(num_stages))

    def stage_sizes(self, h: int, w: int) -> list[tuple[int, int]]:
        """Grids (2h, 2w), (4h, 4w), ... that the stages output for an h x w patch grid."""
        return [(h * 2 ** (i + 1), w * 2 ** (i + 1)) for i in range(len(self.stages))]

    def forward(self, x: torch.Tensor, skips: list[torch.Tensor] | None = None) -> torch.Tensor:
        """skips: optional maps (B, N, 2^(i+1) h, 2^(i+1) w, out_dim) added after stage i
        (`PixelStem`); None keeps the paper's upscaler."""
        for i, stage in enumerate(self.stages):
            x = pixel_shuffle_channels_last(stage(x), 2)
            if skips is not None:
                x = x + skips[i].to(x.dtype)
        return x


class FeatureBridge(nn.Module):
    """E_i (B, N, h, w, enc_dim), F_i (B, N, h, w, dec_dim) -> G_i (B, N, h, w, hidden_dim),
    M_i (B, N, 4h, 4w, mask_dim).

    feature_mode picks the inputs ("E+F" as in the paper, or "E" / "F" for the ablation). The
    gradient flowing back into F_i is multiplied by `grad_scale`; E_i gets no such scaling (the
    encoder is frozen in the paper).
    """

    def __init__(
        self,
        enc_dim: int,
        dec_dim: int,
        hidden_dim: int,
        mask_dim: int,
        bridge_hidden_dim: int,
        feature_mode: FeatureMode = "E+F",
        grad_scale: float = 0.1,
    ) -> None:
        super().__init__()
        in_dims = {"E+F": enc_dim + dec_dim, "E": enc_dim, "F": dec_dim}
        if feature_mode not in in_dims:
            raise ValueError(f"feature_mode must be one of {list(in_dims)}, got {feature_mode!r}")
        self.feature_mode = feature_mode
        self.grad_scale = float(grad_scale)
        self.mlp = Mlp(in_dims[feature_mode], bridge_hidden_dim, hidden_dim)
        self.upscaler = PixelShuffleUpscaler(hidden_dim, mask_dim)

    def forward(
        self,
        enc_features: torch.Tensor,
        dec_features: torch.Tensor,
        skips: list[torch.Tensor] | None = None,
        token_addition: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """skips: see `PixelShuffleUpscaler`; token_addition (B, N, h, w, hidden_dim): added to G_i
        (`ImageFeatureBranch`); None for both is the paper's bridge."""
        if enc_features.shape[:-1] != dec_features.shape[:-1]:
            raise ValueError(
                f"encoder features {tuple(enc_features.shape)} and decoder features "
                f"{tuple(dec_features.shape)} must share (B, N, h, w)"
            )
        parts = []
        if "E" in self.feature_mode:
            parts.append(enc_features)
        if "F" in self.feature_mode:
            parts.append(scale_gradient(dec_features, self.grad_scale))
        tokens = self.mlp(torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0])
        if token_addition is not None:
            tokens = tokens + token_addition.to(tokens.dtype)
        return tokens, self.upscaler(tokens, skips)
