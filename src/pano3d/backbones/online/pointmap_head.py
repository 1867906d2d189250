"""Linear pointmap head of the online backbone and the official post-processing.

Head: Linear(D_dec -> 7 * p * p) per token, then `pixel_shuffle(p)`; output channel c of pixel
(p*py + dy, p*px + dx) is feature `c*p*p + dy*p + dx` of token (py, px). Channels:
[0:3] global pointmap (reference-camera frame), [3:6] local pointmap (own camera), [6] confidence.
Activations: NORM_EXP `v / |v| * expm1(|v|)` (or linear) for points, `1 + exp(x)` for confidence.
The head and the post-processing run in fp32 even under autocast, as in the official code.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.backbones.online.config import HEAD_CHANNELS


class LinearPointmapHead(nn.Module):
    """tokens (B, T, D) with T = (H/p)*(W/p) -> raw (B, H, W, 7) in fp32."""

    def __init__(self, dim: int, patch_size: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Linear(dim, HEAD_CHANNELS * patch_size * patch_size)

    @torch.no_grad()
    def reset_confidence(self) -> None:
        """Zero the confidence channel's weights and bias: raw 0, confidence 1 + e^0 = 2 everywhere.

        A confidence trained down to its floor (raw -> -inf, C = 1 + e^raw -> 1) gets gradients
        scaled by e^raw ~ 0 and cannot leave it under any loss; from raw 0 it gets full ones."""
        p2 = self.patch_size**2
        self.set_confidence_rows(torch.zeros(p2, self.proj.in_features), torch.zeros(p2))

    @property
    def confidence_rows(self) -> slice:
        """Rows of `proj` that output the confidence channel (channel 6 of pixel_shuffle)."""
        return slice(6 * self.patch_size**2, 7 * self.patch_size**2)

    @torch.no_grad()
    def set_confidence_rows(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        """Replace the confidence channel: weight (p*p, D), bias (p*p); row dy*p + dx gives the raw
        confidence of pixel (dy, dx) inside each token's patch (C = 1 + e^raw)."""
        rows = self.confidence_rows
        self.proj.weight[rows] = weight.to(self.proj.weight)
        self.proj.bias[rows] = bias.to(self.proj.bias)

    def forward(self, tokens: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
        H, W = image_size
        p = self.patch_size
        with torch.autocast(device_type=tokens.device.type, enabled=False):
            x = F.linear(tokens.float(), self.proj.weight.float(), self.proj.bias.float())
            x = x.transpose(-1, -2).reshape(tokens.shape[0], -1, H // p, W // p)
            return F.pixel_shuffle(x, p).permute(0, 2, 3, 1)


def apply_pointmap_activation(xyz: torch.Tensor, activation: str) -> torch.Tensor:
    """(..., 3) raw -> points. norm_exp: v / max(|v|, 1e-8) * expm1(|v|); linear: identity."""
    if activation == "linear":
        return xyz
    if activation != "norm_exp":
        raise ValueError(f"unknown pointmap activation {activation!r}")
    norm = xyz.norm(dim=-1, keepdim=True)
    return xyz / norm.clip(min=1e-8) * torch.expm1(norm)


def postprocess_raw(raw: torch.Tensor, activation: str = "norm_exp") -> dict[str, torch.Tensor]:
    """raw (..., H, W, 7) -> {"points", "local_points" (..., H, W, 3), "conf" (..., H, W)} in fp32."""
    with torch.autocast(device_type=raw.device.type, enabled=False):
        raw = raw.float()
        return {
            "points": apply_pointmap_activation(raw[..., 0:3], activation),
            "local_points": apply_pointmap_activation(raw[..., 3:6], activation),
            "conf": 1.0 + raw[..., 6].exp(),
        }
