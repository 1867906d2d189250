"""Per-frame helpers shared by the real-dataset readers: resizing to one resolution and poses.

Resizing follows `pano3d.data.transforms` (OpenCV pixel centres): scaling by s maps u to
(u + 0.5)·s − 0.5, so fx' = s·fx and cx' = (cx + 0.5)·s − 0.5. Colour is resampled bilinearly
(antialiased); depth and label maps by nearest neighbour so every value is a real measurement.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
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


class RealScene:
    """What the three real-data scene readers share: `name`, `class_set`, a `read_frame(frame_id)`
    that returns one frame dict, and `read(frame_ids)` that stacks them into a sample dict."""

    name: str
    class_set: ClassSet

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def frame(self, rgb, depth, intrinsics, pose, semantic, instance) -> dict[str, np.ndarray]:
        """One frame dict; instance ids are kept for thing pixels only (`thing_instances`)."""
        return {
            "rgb": rgb,
            "depth": depth,
            "intrinsics": intrinsics,
            "pose": pose,
            "semantic": semantic,
            "instance": thing_instances(semantic, instance, self.class_set),
        }

    def read(self, frame_ids: Sequence[int]) -> dict:
        """Sample dict (`pano3d.data.sample`) of `frame_ids`, in that order."""
        frames = [self.read_frame(int(i)) for i in frame_ids]
        return frames_to_sample(frames, self.class_set, self.name, frame_ids)


def scene_folders(
    root: str | Path, dataset: str, scene_names: Sequence[str] | None, keep: Callable[[Path], bool]
) -> list[Path]:
    """The sub-folders of `root` that `keep` accepts, sorted by name, or exactly `scene_names`."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{dataset} folder {root} does not exist")
    if scene_names is None:
        return sorted(p for p in root.iterdir() if p.is_dir() and keep(p))
    return [root / name for name in scene_names]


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
