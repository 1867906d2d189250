"""Sample-dict transforms shared by all readers: resize + crop that keeps intrinsics consistent,
scale jitter (zoom), horizontal flips of whole sequences, and seeded colour jitter.

Pixel convention (OpenCV): pixel (u, v) has its centre at integer coordinates. Resizing a W-wide
image to W' = sx * W maps a continuous coordinate u to (u + 0.5) * sx - 0.5, so
    fx' = sx * fx,  cx' = (cx + 0.5) * sx - 0.5,  and cropping at x0 gives cx'' = cx' - x0.
Depth, semantic and instance maps are resampled by nearest neighbour (source pixel
floor((u' + 0.5) / sx)), so every output pixel carries a real measured value; RGB is resampled
with antialiased bilinear filtering.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from pano3d.data.sampler import sampler_rng


@dataclass
class ColorJitterConfig:
    """Factors drawn uniformly from [1 - x, 1 + x], applied as brightness, contrast, saturation."""

    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    per_frame: bool = False  # False: one draw for the whole sequence


@dataclass
class TransformConfig:
    """size: output (width, height), None keeps the input size; crop: where the output window sits;
    zoom: (min, max) extra magnification drawn uniformly per sequence before cropping (1 = the
    smallest resize that covers `size`); hflip: probability of mirroring the whole sequence."""

    size: tuple[int, int] | None = None
    crop: Literal["center", "random"] = "center"
    jitter: ColorJitterConfig | None = field(default_factory=ColorJitterConfig)
    seed: int = 0
    zoom: tuple[float, float] = (1.0, 1.0)
    hflip: float = 0.0


def _grayscale(images: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) -> (N, 1, H, W) luma."""
    weights = torch.tensor([0.299, 0.587, 0.114], dtype=images.dtype).view(1, 3, 1, 1)
    return (images * weights).sum(dim=1, keepdim=True)


def color_jitter(images: torch.Tensor, cfg: ColorJitterConfig, rng: np.random.Generator) -> torch.Tensor:
    """Brightness, contrast and saturation jitter. images (N, 3, H, W) in [0, 1] -> same shape, in [0, 1]."""
    n = images.shape[0]
    draws = 1 if not cfg.per_frame else n

    def factors(strength: float) -> torch.Tensor:
        values = rng.uniform(max(0.0, 1 - strength), 1 + strength, size=draws)
        return torch.tensor(np.broadcast_to(values, (n,)).copy(), dtype=images.dtype).view(n, 1, 1, 1)

    brightness, contrast, saturation = factors(cfg.brightness), factors(cfg.contrast), factors(cfg.saturation)
    out = (images * brightness).clamp(0, 1)
    mean = _grayscale(out).mean(dim=(2, 3), keepdim=True)
    out = ((out - mean) * contrast + mean).clamp(0, 1)
    gray = _grayscale(out)
    return ((out - gray) * saturation + gray).clamp(0, 1)


def _nearest_index(out_len: int, scale: float, offset: int, in_len: int) -> torch.Tensor:
    positions = torch.arange(offset, offset + out_len, dtype=torch.float64)
    return torch.floor((positions + 0.5) / scale).long().clamp_(0, in_len - 1)


def resize_crop(sample: dict, resized: tuple[int, int], box: tuple[int, int, int, int]) -> dict:
    """Resize every frame to `resized` = (W', H'), then crop `box` = (x0, y0, width, height) of it.

    Returns a new sample dict with images, depth, semantic, instance and intrinsics updated.
    """
    _, _, h, w = sample["images"].shape
    new_w, new_h = resized
    x0, y0, crop_w, crop_h = box
    if not (
        0 <= x0 and 0 <= y0 and x0 + crop_w <= new_w and y0 + crop_h <= new_h and crop_w > 0 and crop_h > 0
    ):
        raise ValueError(f"crop box {box} is not inside the resized image {resized}")
    sx, sy = new_w / w, new_h / h
    out = dict(sample)
    images = sample["images"]
    if (new_w, new_h) != (w, h):
        images = F.interpolate(images, size=(new_h, new_w), mode="bilinear", align_corners=False,
                               antialias=True).clamp_(0, 1)  # fmt: skip
    out["images"] = images[:, :, y0 : y0 + crop_h, x0 : x0 + crop_w].contiguous()
    rows = _nearest_index(crop_h, sy, y0, h)
    cols = _nearest_index(crop_w, sx, x0, w)
    for key in ("depth", "semantic", "instance"):
        out[key] = sample[key][:, rows][:, :, cols].contiguous()
    k = sample["intrinsics"].clone()
    k[:, 0, 0] *= sx
    k[:, 1, 1] *= sy
    k[:, 0, 1] *= sx
    k[:, 0, 2] = (k[:, 0, 2] + 0.5) * sx - 0.5 - x0
    k[:, 1, 2] = (k[:, 1, 2] + 0.5) * sy - 0.5 - y0
    out["intrinsics"] = k
    return out


def hflip_sample(sample: dict) -> dict:
    """Mirror every frame left-right, consistently for the whole sequence.

    The mirrored scene is the original seen through x -> -x in every camera and in the world:
    cx' = W - 1 - cx, the skew changes sign, and camera-to-world poses become M @ T @ M with
    M = diag(-1, 1, 1, 1), so depth-lifted points of all frames still agree in the world frame.
    """
    out = dict(sample)
    out["images"] = sample["images"].flip(-1)
    for key in ("depth", "semantic", "instance"):
        out[key] = sample[key].flip(-1)
    width = sample["images"].shape[-1]
    k = sample["intrinsics"].clone()
    k[:, 0, 2] = (width - 1) - k[:, 0, 2]
    k[:, 0, 1] = -k[:, 0, 1]
    out["intrinsics"] = k
    mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=sample["camera_poses"].dtype))
    out["camera_poses"] = mirror @ sample["camera_poses"] @ mirror
    return out


def fit_box(
    in_size: tuple[int, int],
    out_size: tuple[int, int],
    mode: str,
    rng: np.random.Generator,
    zoom: float = 1.0,
) -> tuple[tuple[int, int], tuple[int, int, int, int]]:
    """Resize so that the image covers `out_size` (keeping aspect ratio) magnified by `zoom`, then a
    centre / random crop box."""
    w, h = in_size
    out_w, out_h = out_size
    scale = max(out_w / w, out_h / h) * zoom
    new_w, new_h = max(out_w, round(w * scale)), max(out_h, round(h * scale))
    if mode == "random":
        x0, y0 = int(rng.integers(0, new_w - out_w + 1)), int(rng.integers(0, new_h - out_h + 1))
    else:
        x0, y0 = (new_w - out_w) // 2, (new_h - out_h) // 2
    return (new_w, new_h), (x0, y0, out_w, out_h)


def apply_transforms(sample: dict, cfg: TransformConfig, epoch: int, index: int) -> dict:
    """Resize / crop to cfg.size and colour-jitter, seeded by (cfg.seed, epoch, index)."""
    rng = sampler_rng(cfg.seed, epoch, index, stream=1)
    if cfg.size is not None:
        _, _, h, w = sample["images"].shape
        zoom = float(rng.uniform(*cfg.zoom)) if cfg.zoom[1] > cfg.zoom[0] else float(cfg.zoom[0])
        resized, box = fit_box((w, h), cfg.size, cfg.crop, rng, zoom)
        if resized != (w, h) or box != (0, 0, w, h):
            sample = resize_crop(sample, resized, box)
    if cfg.hflip > 0 and float(rng.uniform()) < cfg.hflip:
        sample = hflip_sample(sample)
    if cfg.jitter is not None:
        sample = dict(sample)
        sample["images"] = color_jitter(sample["images"], cfg.jitter, rng)
    return sample
