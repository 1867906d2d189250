"""Per-frame helpers shared by the real-dataset readers: resizing to one resolution and poses.

Resizing follows `pano3d.data.transforms` (OpenCV pixel centres): scaling by s maps u to
(u + 0.5)·s − 0.5, so fx' = s·fx and cx' = (cx + 0.5)·s − 0.5. Colour is resampled bilinearly
(antialiased); depth and label maps by nearest neighbour so every value is a real measurement.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.classes import ClassSet
from pano3d.data.sample import make_sample
from pano3d.errors import UserError

# nerfstudio / OpenGL camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward)
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def resize_rgb(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 -> (height, width, 3) uint8; size is (height, width)."""
    if rgb.shape[:2] == size:
        return rgb
    return np.asarray(Image.fromarray(rgb).resize((size[1], size[0]), Image.Resampling.BILINEAR))


def resize_nearest(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) map -> (height, width), source pixel floor((u' + 0.5) / s) for each output pixel."""
    h, w = array.shape
    if (h, w) == size:
        return array
    rows = np.minimum(((np.arange(size[0]) + 0.5) * h / size[0]).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(size[1]) + 0.5) * w / size[1]).astype(np.int64), w - 1)
    return array[rows[:, None], cols[None, :]]


def scale_intrinsics(k: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) K for an image resized from (H, W) to (H', W')."""
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    out = np.array(k, dtype=np.float64)
    out[0, 0], out[0, 1], out[0, 2] = k[0, 0] * sx, k[0, 1] * sx, (k[0, 2] + 0.5) * sx - 0.5
    out[1, 1], out[1, 2] = k[1, 1] * sy, (k[1, 2] + 0.5) * sy - 0.5
    return out


def read_pose_or_none(path: Path) -> np.ndarray | None:
    """4×4 camera-to-world from a text file; None when tracking was lost (ScanNet writes -inf)."""
    if not path.is_file():
        raise UserError(f"missing file {path}; the scene export is incomplete")
    try:
        values = np.array(path.read_text(encoding="utf-8").split(), dtype=np.float64)
    except ValueError:
        raise UserError(f"{path}: expected 16 numbers (a 4x4 camera-to-world matrix)") from None
    if values.size != 16:
        raise UserError(f"{path}: expected 16 numbers (a 4x4 camera-to-world matrix), got {values.size}")
    pose = values.reshape(4, 4)
    return pose if np.isfinite(pose).all() else None


def map_labels(raw: np.ndarray, lookup: np.ndarray, path: Path) -> np.ndarray:
    """Raw label ids (H, W) -> class indices via `lookup` (-1 = ignore); ids beyond it are an error."""
    if raw.size and raw.max() >= len(lookup):
        raise UserError(f"{path}: label id {int(raw.max())} is beyond the label map ({len(lookup)} ids)")
    return lookup[raw]


def thing_instances(semantic: np.ndarray, instance: np.ndarray, class_set: ClassSet) -> np.ndarray:
    """Instance ids where the pixel's class is a thing, 0 elsewhere (stuff, ignore = -1)."""
    is_thing = np.asarray(class_set.thing_mask + (False,))[semantic]  # semantic -1 picks the False
    return np.where(is_thing, instance, 0)


def frames_to_sample(
    frames: list[dict[str, np.ndarray]], class_set: ClassSet, scene: str, frame_ids: Sequence[int]
) -> dict:
    """Per-frame numpy dicts (rgb, depth, intrinsics, pose, semantic, instance) -> a sample dict."""
    if not frames:
        raise UserError(f"{scene}: no frames requested")
    keys = ("rgb", "depth", "intrinsics", "pose", "semantic", "instance")
    return make_sample(
        *(np.stack([f[key] for f in frames]) for key in keys),
        class_set.names,
        class_set.thing_mask,
        scene,
        [int(i) for i in frame_ids],
    )
