"""ScanNet / ScanNet200 scenes exported by ScanNet's SensReader plus the 2D label images.

Layout of one scene folder (`<root>/scene0000_00/`):

    color/<i>.jpg                 1296×968 RGB
    depth/<i>.png                 640×480 uint16 millimetres, 0 = invalid
    pose/<i>.txt                  4×4 camera-to-world (OpenCV axes); -inf rows = tracking lost
    intrinsic/intrinsic_color.txt 4×4, K in the top-left (colour resolution)
    intrinsic/intrinsic_depth.txt 4×4, K in the top-left (depth resolution)
    label-filt/<i>.png            uint16 raw ScanNet category ids (or NYU40 ids), 0 = unannotated
    instance-filt/<i>.png         object ids, consistent over the scene, 0 = none

Every output frame has the depth resolution (`resolution: depth`, the usual choice: colour is
downsized, K from `intrinsic_depth.txt`) or the colour resolution (`resolution: color`: depth and
labels upsampled by nearest neighbour, K from `intrinsic_color.txt`). Labels map to ScanNet20 or
ScanNet200 indices (`labels.py`); instance ids are kept for thing classes only (stuff and ignored
pixels get 0). Frames are first thinned to every `frame_step`-th (the paper: 20), and frames with a
lost pose are dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np

from pano3d.classes import ClassSet, load_class_set
from pano3d.data.io import read_depth_png, read_matrix_txt, read_rgb, read_uint_png
from pano3d.data.real.frames import (
    frames_to_sample,
    map_labels,
    read_pose_or_none,
    resize_rgb,
    thing_instances,
)
from pano3d.data.real.labels import scannet_lookup
from pano3d.errors import UserError
from pano3d.geometry.arrays import nearest_resize as resize_nearest


@dataclass
class ScanNetConfig:
    classes: Literal["scannet20", "scannet200"] = "scannet20"
    label_source: Literal["raw", "nyu40"] = "raw"  # ids stored in label-filt/
    label_map_tsv: Path | None = None  # scannetv2-labels.combined.tsv (raw ids -> ScanNet20)
    frame_step: int = 20
    resolution: Literal["depth", "color"] = "depth"
    depth_scale: float = 1000.0  # depth PNG units per metre

    def validate(self) -> None:
        if self.frame_step < 1 or self.depth_scale <= 0:
            raise UserError("ScanNet config: needs frame_step >= 1 and depth_scale > 0")


class ScanNetScene:
    """One exported scene; a `SceneSource` for `pano3d.data.dataset.SequenceDataset`."""

    def __init__(self, path: str | Path, cfg: ScanNetConfig, class_set: ClassSet, lookup: np.ndarray):
        self.path = Path(path)
        self.name = self.path.name
        self.cfg = cfg
        self.class_set = class_set
        self.lookup = lookup
        for folder in ("color", "depth", "pose", "intrinsic", "label-filt", "instance-filt"):
            if not (self.path / folder).is_dir():
                raise UserError(f"missing folder {self.path / folder}; not a ScanNet scene export")

    @cached_property
    def frame_ids(self) -> list[int]:
        """Every `frame_step`-th colour frame whose pose is valid (poses read once, lazily)."""
        stems = sorted(int(p.stem) for p in (self.path / "color").glob("*.jpg") if p.stem.isdigit())
        kept = [i for i in stems[:: self.cfg.frame_step] if read_pose_or_none(self._pose_path(i)) is not None]
        if not kept:
            raise UserError(f"{self.path}: no frames with a valid pose (color/*.jpg, pose/*.txt)")
        return kept

    def _pose_path(self, frame_id: int) -> Path:
        return self.path / "pose" / f"{frame_id}.txt"

    @cached_property
    def _intrinsics(self) -> np.ndarray:
        name = "intrinsic_depth.txt" if self.cfg.resolution == "depth" else "intrinsic_color.txt"
        return read_matrix_txt(self.path / "intrinsic" / name)[:3, :3]

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        """rgb (H, W, 3) uint8, depth (H, W) m, intrinsics (3, 3), pose (4, 4), semantic / instance (H, W)."""
        rgb = read_rgb(self.path / "color" / f"{frame_id}.jpg")
        depth = read_depth_png(self.path / "depth" / f"{frame_id}.png", self.cfg.depth_scale)
        size = depth.shape if self.cfg.resolution == "depth" else rgb.shape[:2]
        label_path = self.path / "label-filt" / f"{frame_id}.png"
        semantic = map_labels(resize_nearest(read_uint_png(label_path), size), self.lookup, label_path)
        instance = resize_nearest(read_uint_png(self.path / "instance-filt" / f"{frame_id}.png"), size)
        pose = read_pose_or_none(self._pose_path(frame_id))
        if pose is None:
            raise UserError(f"{self._pose_path(frame_id)}: tracking lost (non-finite pose); skip this frame")
        return {
            "rgb": resize_rgb(rgb, size),
            "depth": resize_nearest(depth, size),
            "intrinsics": self._intrinsics,
            "pose": pose,
            "semantic": semantic,
            "instance": thing_instances(semantic, instance, self.class_set),
        }

    def read(self, frame_ids: Sequence[int]) -> dict:
        """Sample dict (`pano3d.data.sample`) of `frame_ids`, in that order."""
        frames = [self.read_frame(int(i)) for i in frame_ids]
        return frames_to_sample(frames, self.class_set, self.name, frame_ids)


def scannet_scenes(
    root: str | Path, cfg: ScanNetConfig, scene_names: Sequence[str] | None = None
) -> list[ScanNetScene]:
    """The scenes under `root` (all `scene*` folders, or `scene_names` e.g. from scannetv2_train.txt)."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"ScanNet folder {root} does not exist")
    class_set = load_class_set(cfg.classes)
    lookup = scannet_lookup(class_set, cfg.label_source, cfg.label_map_tsv)
    if scene_names is None:
        paths = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("scene"))
    else:
        paths = [root / name for name in scene_names]
        missing = [p.name for p in paths if not p.is_dir()]
        if missing:
            raise UserError(f"{root}: scenes {missing[:3]} of the split list are missing")
    if not paths:
        raise UserError(f"{root} holds no scene* folders (ScanNet SensReader exports)")
    return [ScanNetScene(p, cfg, class_set, lookup) for p in paths]
