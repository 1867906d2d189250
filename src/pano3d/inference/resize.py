"""Resizing frames for each backbone, keeping track of what was done.

By default every frame is resized whole, at its own aspect ratio: no pixel is lost.

- Online (MUSt3R family): `resolution=512` gives a long side of 512 and the short side of the
  first frame's aspect ratio rounded to the patch size p (with `crop`: the nearest of the official
  MUSt3R training shapes 512x{384,336,288,256,160}; portrait: swapped); any other value R spends
  the token budget of an RxR input, (R/p)^2 patches, on the frame's own aspect ratio (landscape
  or portrait, both sides multiples of p).
- All-to-all (Pi3 family): the first frame's aspect ratio at most `max_pixels` pixels, both sides
  multiples of 14.

Both sides must be patch multiples, so the frame's aspect ratio is kept to within a patch. With
`crop=True` (`--crop`) the online backbone takes R x R (the official MUSt3R-224 input), and every
frame is centre-cropped to the chosen aspect ratio before it is resized.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image

from pano3d.errors import UserError

MUST3R_512_HEIGHTS = (384, 336, 288, 256, 160)
MAX_RESOLUTION = 4096  # online backbone side, pixels
MAX_PIXELS = 4096 * 4096  # all-to-all pixel budget per frame


def online_target_size(
    height: int, width: int, resolution: int = 224, patch: int = 16, crop: bool = False
) -> tuple[int, int]:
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
        if crop:
            short = min(MUST3R_512_HEIGHTS, key=lambda h: abs(h / 512 - aspect))
        else:
            short = max(patch, int(round(512 * aspect / patch)) * patch)
        return (512, short) if portrait else (short, 512)
    side = max(1, int(round(resolution / patch)))
    if crop:
        return side * patch, side * patch
    return token_budget_size(height, width, side * side, patch)


def token_budget_size(height: int, width: int, tokens: int, patch: int) -> tuple[int, int]:
    """(H, W), multiples of `patch`, with between 80 % and 100 % of `tokens` patches (fewer only
    when nothing else fits) and the aspect ratio nearest to width / height (ties: more patches)."""
    aspect = width / height
    best = None
    for rows in range(1, tokens + 1):
        widest = tokens // rows
        if widest < 1:
            break
        ideal = rows * aspect
        for cols in {min(widest, max(1, math.floor(ideal))), min(widest, max(1, math.ceil(ideal)))}:
            key = (rows * cols < 0.8 * tokens, abs(math.log(cols / rows / aspect)), -rows * cols)
            if best is None or key < best[0]:
                best = (key, rows, cols)
    return best[1] * patch, best[2] * patch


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


def crop_box(h: int, w: int, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """The centre crop (left, top, right, bottom) of an h x w frame to the aspect ratio of `size`."""
    target_aspect = size[1] / size[0]
    if w / h > target_aspect:
        new_w = max(1, int(round(h * target_aspect)))
        left = (w - new_w) // 2
        return (left, 0, left + new_w, h)
    new_h = max(1, int(round(w / target_aspect)))
    top = (h - new_h) // 2
    return (0, top, w, top + new_h)


def crop_resize(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Centre-crop (H, W, 3) uint8 to the aspect ratio of `size` = (h, w), then resize (Lanczos).

    Returns the resized image and the crop box (left, top, right, bottom) in input pixels.
    """
    box = crop_box(*image.shape[:2], size)
    return _resize(image, box, size), box


def _resize(image: np.ndarray, box: tuple[int, int, int, int], size: tuple[int, int]) -> np.ndarray:
    pil = Image.fromarray(image)
    if box != (0, 0, image.shape[1], image.shape[0]):
        pil = pil.crop(box)
    if pil.size != (size[1], size[0]):
        pil = pil.resize((size[1], size[0]), Image.Resampling.LANCZOS)
    return np.asarray(pil)


def fit_frame(
    image: np.ndarray, size: tuple[int, int], crop: bool = False
) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """(H, W, 3) uint8 -> (size[0], size[1], 3): the whole frame resized, or with `crop` centre-cropped
    to the aspect ratio of `size` first. Returns it and the box of input pixels used."""
    if crop:
        return crop_resize(image, size)
    box = (0, 0, image.shape[1], image.shape[0])
    return _resize(image, box, size), box


def prepare_frames(
    images: list[np.ndarray], size: tuple[int, int], crop: bool = False
) -> tuple[np.ndarray, list[tuple[int, int, int, int]], list[str]]:
    """Resize every frame to `size` (see `fit_frame`). Returns (N, H, W, 3) uint8, the boxes of input
    pixels used, and notes saying what was done (`resize_notes`, shown on the console)."""
    out, boxes = [], []
    for image in images:
        resized, box = fit_frame(image, size, crop)
        out.append(resized)
        boxes.append(box)
    return np.stack(out), boxes, resize_notes([img.shape[:2] for img in images], size, crop)


def resize_notes(shapes: list[tuple[int, int]], size: tuple[int, int], crop: bool = False) -> list[str]:
    """What `fit_frame` did to frames of these (H, W) shapes, as notes (one line for all, then one
    per cropped or stretched frame); shared by predict and --stream."""
    notes = []
    first_aspect = shapes[0][1] / shapes[0][0]
    for i, (h, w) in enumerate(shapes):
        box = crop_box(h, w, size) if crop else (0, 0, w, h)
        if box != (0, 0, w, h):
            notes.append(f"frame {i}: centre-cropped {w}x{h} to {box[2] - box[0]}x{box[3] - box[1]} (--crop)")
        elif not crop and abs(math.log((w / h) / first_aspect)) > 0.05:
            notes.append(
                f"frame {i}: {w}x{h} stretched to {size[1]}x{size[0]} (aspect ratio {w / h:.2f} -> "
                f"{size[1] / size[0]:.2f}: frames of different shapes share the first one's size)"
            )
    sizes = set(shapes)
    how = "centre-cropped and resized" if crop else "resized whole (every pixel kept)"
    notes.insert(
        0,
        f"{how} {len(shapes)} frame(s) to {size[1]}x{size[0]} (aspect ratio {first_aspect:.2f} -> "
        f"{size[1] / size[0]:.2f})"
        + (f" (input sizes: {', '.join(f'{w}x{h}' for h, w in sorted(sizes))})" if len(sizes) < 6 else ""),
    )
    return notes
