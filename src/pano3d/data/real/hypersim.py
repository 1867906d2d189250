"""HyperSim scenes in the layout of Apple's download (`ml-hypersim`), for zero-shot tests.

One trajectory = one scene source, named `<scene>_<cam>` (e.g. `ai_001_001_cam_00`):

    <scene>/_detail/metadata_scene.csv                      `meters_per_asset_unit`
    <scene>/_detail/<cam>/camera_keyframe_positions.hdf5     (F, 3) camera centres, asset units
    <scene>/_detail/<cam>/camera_keyframe_orientations.hdf5  (F, 3, 3) camera-to-world rotations
    <scene>/images/scene_<cam>_final_preview/frame.<i>.tonemap.jpg
    <scene>/images/scene_<cam>_geometry_hdf5/frame.<i>.depth_meters.hdf5       distance to the camera centre
    <scene>/images/scene_<cam>_geometry_hdf5/frame.<i>.semantic.hdf5            NYU40 ids, -1 = none
    <scene>/images/scene_<cam>_geometry_hdf5/frame.<i>.semantic_instance.hdf5   -1 = none

Each HDF5 file holds one array named `dataset`. HyperSim cameras look down −z with +y up (OpenGL
axes); poses are converted to OpenCV. Intrinsics are the scene's own, from the toolkit's
`metadata_camera_parameters.csv` (`M_proj`, shipped as package data; `hypersim_cameras.py` derives K and
the rotation of the tilt-shift optical axis, which is folded into the pose). Depth is stored as the
Euclidean distance along each pixel's ray and converted to z-depth of that camera; NaN (e.g. windows)
becomes 0 = invalid. Classes are NYU40; instance ids are shifted by +1 so that 0 means none.
Reading needs the optional `h5py` package.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from pano3d.classes import load_class_set
from pano3d.data.io import read_rgb
from pano3d.data.real.frames import OPENGL_TO_OPENCV, RealScene, scene_folders
from pano3d.data.real.hypersim_cameras import scene_camera, standard_intrinsics
from pano3d.data.real.labels import lookup_from_ids
from pano3d.errors import UserError

__all__ = ["HypersimConfig", "HypersimScene", "distance_to_depth", "hypersim_scenes", "standard_intrinsics"]
_FRAME = re.compile(r"^frame\.(\d+)\.tonemap\.jpg$")


@dataclass
class HypersimConfig:
    frame_step: int = 2  # the paper's zero-shot protocol keeps every 2nd frame

    def validate(self) -> None:
        if self.frame_step < 1:
            raise UserError("HyperSim config: needs frame_step >= 1")


def read_hdf5(path: Path) -> np.ndarray:
    """The `dataset` array of a HyperSim HDF5 file."""
    try:
        import h5py
    except ImportError:
        raise UserError("reading HyperSim needs the h5py package: pip install h5py") from None
    if not path.is_file():
        raise UserError(f"missing file {path}; the HyperSim download is incomplete")
    try:
        with h5py.File(path, "r") as handle:
            return np.asarray(handle["dataset"])
    except (OSError, KeyError) as exc:
        raise UserError(f"cannot read {path} ({exc}); expected an HDF5 file with a 'dataset' array") from None


def distance_to_depth(distance: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Euclidean ray length (H, W) -> z-depth (H, W) for pinhole K (skew allowed); NaN / inf -> 0."""
    h, w = distance.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(k).T  # (H, W, 3), z = 1
    depth = distance.astype(np.float64) / np.linalg.norm(rays, axis=-1)
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def meters_per_asset_unit(scene_dir: Path) -> float:
    path = scene_dir / "_detail" / "metadata_scene.csv"
    if not path.is_file():
        raise UserError(f"missing file {path}; the HyperSim download is incomplete")
    with open(path, encoding="utf-8", newline="") as handle:
        for row in csv.DictReader(handle):
            if row.get("parameter_name") == "meters_per_asset_unit":
                return float(row["parameter_value"])
    raise UserError(f"{path}: no 'meters_per_asset_unit' row")


class HypersimScene(RealScene):
    """One camera trajectory of a HyperSim scene; a `SceneSource` for `SequenceDataset`."""

    def __init__(self, scene_dir: str | Path, camera: str, cfg: HypersimConfig):
        self.scene_dir = Path(scene_dir)
        self.camera = camera
        self.cfg = cfg
        self.name = f"{self.scene_dir.name}_{camera}"
        self.class_set = load_class_set("nyu40")
        self.lookup = lookup_from_ids(self.class_set.ids, size=max(self.class_set.ids) + 1)
        self.image_dir = self.scene_dir / "images" / f"scene_{camera}_final_preview"
        self.geometry_dir = self.scene_dir / "images" / f"scene_{camera}_geometry_hdf5"
        if not self.image_dir.is_dir():
            raise UserError(f"missing folder {self.image_dir}; not a HyperSim scene")

    @cached_property
    def frame_ids(self) -> list[int]:
        ids = sorted(int(m.group(1)) for p in self.image_dir.iterdir() if (m := _FRAME.match(p.name)))
        if not ids:
            raise UserError(f"{self.image_dir}: no frame.<i>.tonemap.jpg images")
        return ids[:: self.cfg.frame_step]

    @cached_property
    def _trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        detail = self.scene_dir / "_detail" / self.camera
        scale = meters_per_asset_unit(self.scene_dir)
        positions = read_hdf5(detail / "camera_keyframe_positions.hdf5") * scale
        return positions, read_hdf5(detail / "camera_keyframe_orientations.hdf5")

    def camera_model(self, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """(K (3, 3), R (3, 3)) of this scene at (height, width) (`hypersim_cameras.scene_camera`)."""
        return scene_camera(self.scene_dir.name, height, width)

    def pose(self, frame_id: int, axis_rotation: np.ndarray | None = None) -> np.ndarray:
        """OpenCV camera-to-world (4, 4); `axis_rotation`: R (camera <- nominal camera), tilt-shift."""
        positions, rotations = self._trajectory
        if frame_id >= len(positions):
            raise UserError(f"{self.name}: frame {frame_id} has no camera keyframe ({len(positions)} stored)")
        c2w = np.eye(4)
        c2w[:3, :3], c2w[:3, 3] = rotations[frame_id], positions[frame_id]
        c2w = c2w @ OPENGL_TO_OPENCV
        if axis_rotation is not None:
            c2w[:3, :3] = c2w[:3, :3] @ np.asarray(axis_rotation).T
        return c2w

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        rgb = read_rgb(self.image_dir / f"frame.{frame_id:04d}.tonemap.jpg")
        k, axis_rotation = self.camera_model(*rgb.shape[:2])
        stem = self.geometry_dir / f"frame.{frame_id:04d}"
        distance = read_hdf5(Path(f"{stem}.depth_meters.hdf5"))
        semantic_raw = read_hdf5(Path(f"{stem}.semantic.hdf5")).astype(np.int64)
        instance = read_hdf5(Path(f"{stem}.semantic_instance.hdf5")).astype(np.int64)
        arrays = {"depth_meters": distance, "semantic": semantic_raw, "semantic_instance": instance}
        for name, array in arrays.items():
            if array.shape != rgb.shape[:2]:
                raise UserError(f"{stem}.{name}.hdf5 is {array.shape}, the image {rgb.shape[:2]}")
        valid = (semantic_raw > 0) & (semantic_raw < len(self.lookup))
        semantic = np.where(valid, self.lookup[np.where(valid, semantic_raw, 0)], -1)
        instance = np.where(instance >= 0, instance + 1, 0)  # HyperSim ids start at 0, -1 = none
        return self.frame(
            rgb, distance_to_depth(distance, k), k, self.pose(frame_id, axis_rotation), semantic, instance
        )


def hypersim_scenes(
    root: str | Path, cfg: HypersimConfig, scene_names: Sequence[str] | None = None
) -> list[HypersimScene]:
    """Every camera trajectory (`images/scene_<cam>_final_preview`) of the scenes under `root`."""
    scene_dirs = scene_folders(root, "HyperSim", scene_names or None, lambda _: True)
    scenes = []
    for scene_dir in scene_dirs:
        images = scene_dir / "images"
        folders = images.glob("scene_*_final_preview")
        cameras = sorted(p.name[len("scene_") : -len("_final_preview")] for p in folders)
        scenes += [HypersimScene(scene_dir, camera, cfg) for camera in cameras]
    if not scenes:
        raise UserError(f"{root} holds no HyperSim trajectories (<scene>/images/scene_<cam>_final_preview)")
    return scenes
