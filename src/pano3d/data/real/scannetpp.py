"""ScanNet++ scenes, undistorted DSLR or iPhone images as commonly preprocessed.

Layout of one scene (`<root>/<scene_id>/`), `<device>` = `dslr` or `iphone`:

    dslr/undistorted_images/<name>.JPG        undistorted DSLR images (toolkit `undistort`)
    dslr/undistorted_depths/<name>.png        uint16 mm depth rendered from the mesh, 0 = invalid
    dslr/nerfstudio/transforms_undistorted.json
    iphone/rgb/<name>.jpg, iphone/depth/<name>.png (uint16 mm, 256×192, upsampled here)
    iphone/nerfstudio/transforms.json
    <device>/panoptic/<name>.png              RGB panoptic id = R + 256·G + 256²·B,
                                              class = id % 256 (top-100 index), instance = id // 256

The nerfstudio JSON gives `fl_x, fl_y, cx, cy, w, h` (shared or per frame; K is rescaled when the
stored images are smaller than `w × h`), and per frame
`file_path` and `transform_matrix` (camera-to-world, OpenGL axes; converted to OpenCV here);
frames with `"is_bad": true` are skipped. Semantic ids ≥ 100 (the −100 / 255 ignore conventions)
become −1; instance ids are kept for the 84 instance classes only. The panoptic encoding follows
PanSt3R's ScanNet++ loader (`inst = id // 256`, `cls = id % 256`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np

from pano3d.classes import load_class_set
from pano3d.data.io import read_depth_png, read_rgb
from pano3d.data.real.frames import (
    OPENGL_TO_OPENCV,
    frames_to_sample,
    thing_instances,
)
from pano3d.errors import UserError
from pano3d.geometry.arrays import nearest_resize as resize_nearest
from pano3d.geometry.arrays import scale_intrinsics

_LAYOUT = {
    "dslr": ("undistorted_images", "undistorted_depths", "transforms_undistorted.json"),
    "iphone": ("rgb", "depth", "transforms.json"),
}


@dataclass
class ScanNetPPConfig:
    device: Literal["dslr", "iphone"] = "dslr"
    frame_step: int = 20
    depth_scale: float = 1000.0

    def validate(self) -> None:
        if self.frame_step < 1 or self.depth_scale <= 0:
            raise UserError("ScanNet++ config: needs frame_step >= 1 and depth_scale > 0")


def decode_panoptic(rgb: np.ndarray, num_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 panoptic PNG -> semantic (H, W) int64 (-1 = ignore), instance (H, W) int64."""
    channels = rgb.astype(np.int64)
    panoptic = channels[..., 0] + 256 * channels[..., 1] + 65536 * channels[..., 2]
    semantic = panoptic % 256
    semantic[semantic >= num_classes] = -1
    return semantic, panoptic // 256


def _intrinsics(entry: dict, shared: dict, path: Path) -> np.ndarray:
    values = {}
    for key in ("fl_x", "fl_y", "cx", "cy"):
        value = entry.get(key, shared.get(key))
        if value is None:
            raise UserError(f"{path}: '{key}' missing (neither per frame nor shared)")
        values[key] = float(value)
    return np.array([[values["fl_x"], 0, values["cx"]], [0, values["fl_y"], values["cy"]], [0, 0, 1]])


class ScanNetPPScene:
    """One ScanNet++ scene; a `SceneSource` for `SequenceDataset`. Frame ids index the sorted frames."""

    def __init__(self, path: str | Path, cfg: ScanNetPPConfig):
        self.path = Path(path)
        self.name = self.path.name
        self.cfg = cfg
        self.class_set = load_class_set("scannetpp100")
        self.device_dir = self.path / cfg.device
        image_dir, depth_dir, transforms = _LAYOUT[cfg.device]
        self.image_dir, self.depth_dir = self.device_dir / image_dir, self.device_dir / depth_dir
        self.transforms_path = self.device_dir / "nerfstudio" / transforms
        if not self.transforms_path.is_file():
            raise UserError(f"missing file {self.transforms_path}; not a ScanNet++ {cfg.device} scene")

    @cached_property
    def _frames(self) -> list[dict]:
        try:
            meta = json.loads(self.transforms_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"{self.transforms_path}: invalid JSON ({exc})") from None
        frames = [f for f in meta.get("frames", []) if not f.get("is_bad", False)]
        if not frames:
            raise UserError(f"{self.transforms_path}: no usable frames")
        frames.sort(key=lambda f: Path(f["file_path"]).name)
        out = []
        for entry in frames:
            c2w = np.asarray(entry["transform_matrix"], dtype=np.float64)
            if c2w.shape != (4, 4) or not np.isfinite(c2w).all():
                raise UserError(f"{self.transforms_path}: bad transform_matrix for {entry['file_path']}")
            out.append(
                {
                    "name": Path(entry["file_path"]).name,
                    "pose": c2w @ OPENGL_TO_OPENCV,
                    "intrinsics": _intrinsics(entry, meta, self.transforms_path),
                    "size": (int(entry.get("h", meta.get("h", 0))), int(entry.get("w", meta.get("w", 0)))),
                }
            )
        return out

    @cached_property
    def frame_ids(self) -> list[int]:
        return list(range(0, len(self._frames), self.cfg.frame_step))

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        frame = self._frames[frame_id]
        stem = Path(frame["name"]).stem
        rgb = read_rgb(self.image_dir / frame["name"])
        size = rgb.shape[:2]
        depth = resize_nearest(read_depth_png(self.depth_dir / f"{stem}.png", self.cfg.depth_scale), size)
        panoptic_path = self.device_dir / "panoptic" / f"{stem}.png"
        panoptic = read_rgb(panoptic_path)
        if panoptic.shape[:2] != size:
            raise UserError(
                f"{panoptic_path} is {panoptic.shape[1]}x{panoptic.shape[0]}, the image "
                f"{size[1]}x{size[0]}; panoptic maps must match the images"
            )
        semantic, instance = decode_panoptic(panoptic, len(self.class_set))
        k = frame["intrinsics"]
        if all(frame["size"]) and frame["size"] != size:  # images stored downscaled from (h, w)
            k = scale_intrinsics(k, frame["size"], size)
        return {
            "rgb": rgb,
            "depth": depth,
            "intrinsics": k,
            "pose": frame["pose"],
            "semantic": semantic,
            "instance": thing_instances(semantic, instance, self.class_set),
        }

    def read(self, frame_ids: Sequence[int]) -> dict:
        """Sample dict (`pano3d.data.sample`) of `frame_ids`, in that order."""
        frames = [self.read_frame(int(i)) for i in frame_ids]
        return frames_to_sample(frames, self.class_set, self.name, frame_ids)


def scannetpp_scenes(
    root: str | Path, cfg: ScanNetPPConfig, scene_names: Sequence[str] | None = None
) -> list[ScanNetPPScene]:
    """Scenes under `root` that have `<device>/nerfstudio/`, or exactly `scene_names`."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"ScanNet++ folder {root} does not exist")
    if scene_names is None:
        paths = sorted(p for p in root.iterdir() if (p / cfg.device / "nerfstudio").is_dir())
    else:
        paths = [root / name for name in scene_names]
    if not paths:
        raise UserError(f"{root} holds no ScanNet++ scenes with {cfg.device}/nerfstudio/")
    return [ScanNetPPScene(p, cfg) for p in paths]
