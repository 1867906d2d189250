"""Optional convolutional stem that adds stride-8 / stride-4 image detail to the mask features.

Not part of the paper's head (off by default, `HeadConfig.stem_channels = 0`). The paper's upscaler
builds the mask features M_i only from the patch tokens, so a 16-px patch is the smallest unit the
masks can resolve from the features themselves: at 160 px, 10 x 10 patches cap 2D mIoU at about
68 % even with perfect per-patch labels. Like Mask2Former's pixel decoder, this stem reads the
image at strides 2, 4 and 8 and adds projections of its stride-8 and stride-4 maps to the outputs
of the two pixel-shuffle stages (an FPN-style top-down merge), which lifts that ceiling for a few
thousand parameters.

    stem = PixelStem(channels=32, out_dim=64)
    skips = stem(images, [(2 * h, 2 * w), (4 * h, 4 * w)])   # [(B, N, 2h, 2w, 64), (B, N, 4h, 4w, 64)]
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ImageNet statistics: the usual input normalisation of convolutional stems
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _conv_block(in_channels: int, out_channels: int, stride: int) -> nn.Sequential:
    """3x3 conv, GroupNorm, GELU. (B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
    groups = max(1, min(8, out_channels // 8))
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False),
        nn.GroupNorm(groups, out_channels),
        nn.GELU(),
    )


class PixelStem(nn.Module):
    """images (B, N, 3, H, W) in [0, 1] -> one (B, N, h_i, w_i, out_dim) skip map per requested size.

    The stem computes stride-4 (`channels` wide) and stride-8 (`2 * channels`) maps; the first
    requested size gets the stride-8 map and the second the stride-4 map, each resized bilinearly
    when its grid differs (patch 14 gives stride-3.5 mask features) and projected to `out_dim`.
    The projections start at zero, so a fresh stem leaves the paper's mask features unchanged.
    """

    def __init__(self, channels: int, out_dim: int) -> None:
        super().__init__()
        self.stride2 = _conv_block(3, channels, 2)
        self.stride4 = nn.Sequential(_conv_block(channels, channels, 2), _conv_block(channels, channels, 1))
        self.stride8 = nn.Sequential(
            _conv_block(channels, 2 * channels, 2), _conv_block(2 * channels, 2 * channels, 1)
        )
        self.project8 = nn.Linear(2 * channels, out_dim)
        self.project4 = nn.Linear(channels, out_dim)
        for projection in (self.project8, self.project4):
            nn.init.zeros_(projection.weight)
            nn.init.zeros_(projection.bias)

    def forward(self, images: torch.Tensor, sizes: list[tuple[int, int]]) -> list[torch.Tensor]:
        """sizes: [(h8, w8), (h4, w4)], the grids of the two upscaler stages."""
        if len(sizes) != 2:
            raise ValueError(f"PixelStem gives two skip maps (stride 8, stride 4); {len(sizes)} sizes asked")
        B, N = images.shape[:2]
        # constants, not buffers: a model built on the meta device and filled from a folder
        # would leave non-persistent buffers without values
        dtype = self.stride2[0].weight.dtype
        mean = torch.tensor(_MEAN, dtype=dtype, device=images.device).view(1, 3, 1, 1)
        std = torch.tensor(_STD, dtype=dtype, device=images.device).view(1, 3, 1, 1)
        x = (images.flatten(0, 1).to(dtype) - mean) / std
        map4 = self.stride4(self.stride2(x))
        map8 = self.stride8(map4)
        out = []
        for feature, size, projection in ((map8, sizes[0], self.project8), (map4, sizes[1], self.project4)):
            if tuple(feature.shape[-2:]) != tuple(size):
                feature = F.interpolate(feature, size=size, mode="bilinear", align_corners=False)
            channels_last = feature.permute(0, 2, 3, 1)
            out.append(projection(channels_last).reshape(B, N, *size, -1))
        return out
