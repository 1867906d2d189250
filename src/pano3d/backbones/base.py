"""Contracts shared by the two reconstruction backbones and the Pano3D head.

Both backbones (online memory = MUSt3R architecture, all-to-all = Pi3 architecture) return a
`GeometryOutput`, which carries the geometry *and* the two feature maps the feature bridge needs:
E_i (encoder tokens) and F_i (final decoder tokens), laid out as patch grids.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class EncoderOutput:
    """Patch tokens of the frozen monocular encoder for N views.

    tokens: (B, N, T, D_enc) with T = h * w patches in row-major order.
    pos:    (B, N, T, 2) int64 patch coordinates (y, x).
    grid:   (h, w) patch grid.
    image_size: (H, W) input resolution in pixels.
    """

    tokens: torch.Tensor
    pos: torch.Tensor
    grid: tuple[int, int]
    image_size: tuple[int, int]
    descriptors: torch.Tensor | None = None  # (B, N, T, D_desc) unit-norm, for the correspondence bias


@dataclass
class GeometryOutput:
    """Geometry and features for N views, pixel-aligned with the input images.

    points:       (B, N, H, W, 3) pointmap in the common frame (MUSt3R: camera of the reference
                  image; Pi3: the frame of its predicted poses).
    local_points: (B, N, H, W, 3) pointmap in each view's own camera frame (OpenCV axes).
    conf:         (B, N, H, W) confidence, >= 1 and larger = more confident (MUSt3R 1 + exp(x);
                  for Pi3 we expose 1 + exp(logit) too so that both read the same).
    camera_poses: (B, N, 4, 4) camera-to-world, or None when not computed.
    enc_features: (B, N, h, w, D_enc) encoder features E_i.
    dec_features: (B, N, h, w, D_dec) final decoder features F_i (what enters the 3D head).
    raw:          backbone-specific raw head output, kept for parity checks (may be None).
    """

    points: torch.Tensor
    local_points: torch.Tensor
    conf: torch.Tensor
    camera_poses: torch.Tensor | None
    enc_features: torch.Tensor
    dec_features: torch.Tensor
    raw: torch.Tensor | None = None
