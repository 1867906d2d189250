"""ScanNet++ scenes (top-100 semantic classes, 84 of them with instances) in the layouts public tools write.

`layout` selects the producer (`scannetpp_layouts.py` has every file name, dtype and convention):

* `toolkit` — the official toolkit's iPhone outputs: `iphone/rgb/`, `iphone/colmap/`, the renderer's
  `iphone/render_depth/` and the 2D semantics step's `obj_ids/` (+ `semantics/`, or the labels of
  `scans/segments_anno.json`) under `semantics_root`.
* `panst3r` — PanSt3R's `tools/preprocess_scannetpp.py` output (`scene_metadata.npz`, `images/`,
  `depth/`, `panoptic/`), DSLR or iPhone frames by name.
* `nerfstudio` — the toolkit's nerfstudio export for images and poses (`dslr/undistorted_images/` +
  `dslr/nerfstudio/transforms_undistorted.json` from `dslr/undistort.py`, or `iphone/rgb/` +
  `iphone/nerfstudio/transforms.json`) with depth in `<device>/undistorted_depths/` (DSLR) or
  `iphone/depth/` (the LiDAR maps, uint16 mm, 256×192, upsampled here) and labels in `<device>/panoptic/`
  (PanSt3R's encoding). No official tool writes the DSLR depth or the panoptic PNGs: this layout is for
  data prepared by other means.

Every layout gives poses as OpenCV camera-to-world in the world frame of the mesh (`scans/`), K in our
pixel-centre convention (rescaled when images are smaller than the calibration), depth in metres
(0 = invalid) resized to the image by nearest neighbour, semantic = top-100 index (-1 = ignore) and
instance ids for the 84 instance classes only.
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
from pano3d.data.real.frames import RealScene, scene_folders
from pano3d.data.real.scannetpp_layouts import (
    FrameRecord,
    colmap_to_ours,
    decode_panoptic,
    nerfstudio_pose,
    panst3r_frames,
    toolkit_frames,
)
from pano3d.errors import UserError
from pano3d.geometry.arrays import nearest_resize as resize_nearest
from pano3d.geometry.arrays import scale_intrinsics

__all__ = ["ScanNetPPConfig", "ScanNetPPScene", "decode_panoptic", "scannetpp_scenes"]

_NERFSTUDIO = {
    "dslr": ("undistorted_images", "undistorted_depths", "transforms_undistorted.json"),
    "iphone": ("rgb", "depth", "transforms.json"),
}
_MARKER = {  # a scene folder of each layout has this
    "nerfstudio": lambda p, device: (p / device / "nerfstudio").is_dir(),
    "panst3r": lambda p, device: (p / "scene_metadata.npz").is_file(),
    "toolkit": lambda p, device: (p / "iphone" / "colmap").is_dir(),
}


@dataclass
class ScanNetPPConfig:
    device: Literal["dslr", "iphone"] = "dslr"
    layout: Literal["nerfstudio", "panst3r", "toolkit"] = "nerfstudio"
    semantics_root: Path | None = None  # layout toolkit: save_dir of semantic/prep/semantics_2d.py
    frame_step: int = 20
    depth_scale: float = 1000.0

    def validate(self) -> None:
        if self.frame_step < 1 or self.depth_scale <= 0:
            raise UserError("ScanNet++ config: needs frame_step >= 1 and depth_scale > 0")
        if self.layout == "toolkit" and self.device != "iphone":
            raise UserError("ScanNet++ layout 'toolkit' reads the iPhone data only (device: iphone)")


def _intrinsics(entry: dict, shared: dict, path: Path) -> np.ndarray:
    values = {}
    for key in ("fl_x", "fl_y", "cx", "cy"):
        value = entry.get(key, shared.get(key))
        if value is None:
            raise UserError(f"{path}: '{key}' missing (neither per frame nor shared)")
        values[key] = float(value)
    k = np.array([[values["fl_x"], 0, values["cx"]], [0, values["fl_y"], values["cy"]], [0, 0, 1]])
    return colmap_to_ours(k)  # nerfstudio keeps COLMAP's pixel-centre convention


class ScanNetPPScene(RealScene):
    """One ScanNet++ scene; a `SceneSource` for `SequenceDataset`. Frame ids index the sorted frames."""

    def __init__(self, path: str | Path, cfg: ScanNetPPConfig):
        cfg.validate()
        self.path = Path(path)
        self.name = self.path.name
        self.cfg = cfg
        self.class_set = load_class_set("scannetpp100")
        if cfg.layout == "nerfstudio":
            self.device_dir = self.path / cfg.device
            image_dir, depth_dir, transforms = _NERFSTUDIO[cfg.device]
            self.image_dir, self.depth_dir = self.device_dir / image_dir, self.device_dir / depth_dir
            self.transforms_path = self.device_dir / "nerfstudio" / transforms
            if not self.transforms_path.is_file():
                raise UserError(f"missing file {self.transforms_path}; not a ScanNet++ {cfg.device} scene")

    @cached_property
    def _frames(self) -> list[FrameRecord]:
        if self.cfg.layout == "panst3r":
            frames = panst3r_frames(self.path, self.cfg.device, len(self.class_set))
        elif self.cfg.layout == "toolkit":
            frames = toolkit_frames(self.path, self.cfg.semantics_root, self.class_set.names)
        else:
            frames = self._nerfstudio_frames()
        if not frames:
            raise UserError(f"{self.path}: no {self.cfg.device} frames in the {self.cfg.layout} layout")
        return frames

    def _nerfstudio_frames(self) -> list[FrameRecord]:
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
            name = Path(entry["file_path"]).name
            stem = Path(name).stem
            panoptic = self.device_dir / "panoptic" / f"{stem}.png"

            def labels(panoptic=panoptic):
                return decode_panoptic(read_rgb(panoptic), len(self.class_set))

            size = (int(entry.get("h", meta.get("h", 0))), int(entry.get("w", meta.get("w", 0))))
            out.append(FrameRecord(
                name, self.image_dir / name, self.depth_dir / f"{stem}.png", nerfstudio_pose(c2w),
                _intrinsics(entry, meta, self.transforms_path), size, labels,
            ))  # fmt: skip
        return out

    @cached_property
    def frame_ids(self) -> list[int]:
        return list(range(0, len(self._frames), self.cfg.frame_step))

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        frame = self._frames[frame_id]
        rgb = read_rgb(frame.image)
        size = rgb.shape[:2]
        depth = resize_nearest(read_depth_png(frame.depth, self.cfg.depth_scale), size)
        semantic, instance = frame.labels()
        if semantic.shape != size:
            raise UserError(
                f"labels of {frame.name} are {semantic.shape[1]}x{semantic.shape[0]}, the image "
                f"{size[1]}x{size[0]}; label maps must match the images"
            )
        k = frame.intrinsics
        if all(frame.size) and frame.size != size:  # images stored downscaled from the calibration
            k = scale_intrinsics(k, frame.size, size)
        return self.frame(rgb, depth, k, frame.pose, semantic, instance)


def scannetpp_scenes(
    root: str | Path, cfg: ScanNetPPConfig, scene_names: Sequence[str] | None = None
) -> list[ScanNetPPScene]:
    """Scenes under `root` that have the layout's files, or exactly `scene_names`."""
    cfg.validate()
    paths = scene_folders(root, "ScanNet++", scene_names, lambda p: _MARKER[cfg.layout](p, cfg.device))
    if not paths:
        where = {"nerfstudio": f"{cfg.device}/nerfstudio/", "panst3r": "scene_metadata.npz",
                 "toolkit": "iphone/colmap/"}[cfg.layout]  # fmt: skip
        raise UserError(f"{root} holds no ScanNet++ scenes with {where}")
    return [ScanNetPPScene(p, cfg) for p in paths]
