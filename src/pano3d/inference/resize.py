"""Resizing frames for each backbone, keeping track of what was done.

- Online (MUSt3R family): `resolution=224` gives 224x224 (centre-crop to square); `resolution=512`
  picks, from the first frame's aspect ratio, the nearest of 512x{384,336,288,256,160} (portrait:
  swapped); any other value R gives RxR rounded to the patch size (our small models).
- All-to-all (Pi3 family): the first frame's aspect ratio at most `max_pixels` pixels, both sides
  multiples of 14.
All frames are centre-cropped to the chosen aspect ratio and resized to one common size.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image

from pano3d.errors import UserError

MUST3R_512_HEIGHTS = (384, 336, 288, 256, 160)
MAX_RESOLUTION = 4096  # online backbone side, pixels
MAX_PIXELS = 4096 * 4096  # all-to-all pixel budget per frame


def online_target_size(height: int, width: int, resolution: int = 224, patch: int = 16) -> tuple[int, int]:
    """(H, W) for the online backbone; see the module docstring. UserError outside [patch, 4096]."""
    if not patch <= resolution <= MAX_RESOLUTION:
        raise UserError(
            f"--resolution {resolution}: must be between {patch} and {MAX_RESOLUTION} pixels "
            "(e.g. 224 or 512)"
        )
    if resolution == 512:
        portrait = height > width
        long_side, short_side = (height, width) if portrait else (width, height)
        aspect = short_side / long_side
        best = min(MUST3R_512_HEIGHTS, key=lambda h: abs(h / 512 - aspect))
        return (512, best) if portrait else (best, 512)
    side = max(patch, int(round(resolution / patch)) * patch)
    return side, side


def all_to_all_target_size(
    height: int, width: int, max_pixels: int = 255_000, patch: int = 14
) -> tuple[int, int]:
    """(H, W) multiples of `patch`, same aspect ratio as (height, width), H*W <= max_pixels."""
    if not patch * patch <= max_pixels <= MAX_PIXELS:
        raise UserError(
            f"--max-pixels {max_pixels}: must be between {patch * patch} and {MAX_PIXELS:,} (default 255,000)"
        )
    scale = math.sqrt(max_pixels / float(height * width))
    h = max(patch, int(height * scale) // patch * patch)
    w = max(patch, int(width * scale) // patch * patch)
    while h * w > max_pixels and (h > patch or w > patch):
        if w >= h:
            w -= patch
        else:
            h -= patch
    return h, w


def crop_resize(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Centre-crop (H, W, 3) uint8 to the aspect ratio of `size` = (h, w), then resize (Lanczos).

    Returns the resized image and the crop box (left, top, right, bottom) in input pixels.
    """
    target_h, target_w = size
    h, w = image.shape[:2]
    target_aspect = target_w / target_h
    if w / h > target_aspect:
        new_w = max(1, int(round(h * target_aspect)))
        left = (w - new_w) // 2
        box = (left, 0, left + new_w, h)
    else:
        new_h = max(1, int(round(w / target_aspect)))
        top = (h - new_h) // 2
        box = (0, top, w, top + new_h)
    pil = Image.fromarray(image).crop(box)
    if pil.size != (target_w, target_h):
        pil = pil.resize((target_w, target_h), Image.Resampling.LANCZOS)
    return np.asarray(pil), box


def prepare_frames(
    images: list[np.ndarray], size: tuple[int, int]
) -> tuple[np.ndarray, list[tuple[int, int, int, int]], list[str]]:
    """Crop/resize every frame to `size`. Returns (N, H, W, 3) uint8, crop boxes, notes."""
    out, boxes, notes = [], [], []
    for i, image in enumerate(images):
        resized, box = crop_resize(image, size)
        out.append(resized)
        boxes.append(box)
        h, w = image.shape[:2]
        if box != (0, 0, w, h):
            notes.append(f"frame {i}: centre-cropped {w}x{h} to {box[2] - box[0]}x{box[3] - box[1]}")
    sizes = {img.shape[:2] for img in images}
    notes.insert(
        0,
        f"resized {len(images)} frames to {size[1]}x{size[0]}"
        + (f" (input sizes: {', '.join(f'{w}x{h}' for h, w in sorted(sizes))})" if len(sizes) < 6 else ""),
    )
    return np.stack(out), boxes, notes
