"""Reader of scene folders written by `pano3d synth` (layout in docs/data_format.md).

    scene = SceneFolder("out/scene_0000")
    sample = scene.read([0, 2, 4])          # the sample dict of `pano3d.data.sample`
    sample = read_sequence("out/scene_0000", [0, 2, 4])

Everything read is validated; problems raise `UserError` naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pano3d.data.io import read_depth_png, read_matrix_txt, read_ply, read_rgb, read_uint_png
from pano3d.data.sample import make_sample
from pano3d.errors import UserError

REQUIRED_META_KEYS = ("class_names", "thing_classes", "instances", "width", "height", "num_frames")


@dataclass
class LabelledMesh:
    """vertices (V, 3) float32; faces (T, 3) int64; colors (V, 3) uint8; semantic (V,) int64
    (-1 = unlabelled); instance (V,) int64 (0 = none)."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray


def check_pose(pose: np.ndarray, path: Path) -> None:
    """A camera-to-world pose must be rigid: orthonormal rotation with det +1, last row 0 0 0 1."""
    rotation = pose[:3, :3]
    if (
        not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6)
        or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-4)
        or np.linalg.det(rotation) < 0
    ):
        raise UserError(
            f"{path}: not a rigid camera-to-world pose (rotation not orthonormal or last row not 0 0 0 1)"
        )


def check_intrinsics(k: np.ndarray, path: Path) -> None:
    if not (k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], [0, 0, 1]) and k[1, 0] == 0):
        raise UserError(f"{path}: not a pinhole intrinsic matrix (need fx, fy > 0 and last row 0 0 1)")


class SceneFolder:
    """One scene folder. `frame_ids` lists the frames on disk; `read(ids)` returns a sample dict."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise UserError(f"scene folder {self.path} does not exist; generate one with 'pano3d synth'")
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise UserError(f"missing file {meta_path}; {self.path} is not a pano3d scene folder")
        try:
            self.meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"{meta_path}: invalid JSON ({exc}); regenerate the scene") from None
        missing = [k for k in REQUIRED_META_KEYS if k not in self.meta]
        if missing:
            raise UserError(f"{meta_path}: missing keys {missing}")
        self.name = str(self.meta.get("name", self.path.name))
        self.class_names = [str(c) for c in self.meta["class_names"]]
        self.thing_classes = [bool(t) for t in self.meta["thing_classes"]]
        if len(self.class_names) != len(self.thing_classes):
            raise UserError(f"{meta_path}: 'class_names' and 'thing_classes' differ in length")
        self.instance_classes = {int(e["id"]): int(e["class_id"]) for e in self.meta["instances"]}
        self._instance_lookup = np.full(max(self.instance_classes, default=0) + 1, -1, dtype=np.int64)
        for instance_id, class_index in self.instance_classes.items():
            self._instance_lookup[instance_id] = class_index
        self.label_offset = int(self.meta.get("label_offset", 1))
        self.depth_scale = float(self.meta.get("depth_scale", 1000.0))
        self.size = (int(self.meta["width"]), int(self.meta["height"]))
        self.color_ext = "jpg" if self.meta.get("image_format") == "jpg" else "png"
        color_dir = self.path / "color"
        if not color_dir.is_dir():
            raise UserError(f"missing folder {color_dir}; the scene folder is incomplete")
        stems = [p.stem for p in color_dir.glob(f"*.{self.color_ext}")]
        self.frame_ids = sorted(int(s) for s in stems if s.isdigit())
        if len(self.frame_ids) != int(self.meta["num_frames"]):
            raise UserError(
                f"{color_dir}: {len(self.frame_ids)} colour images but meta.json says "
                f"{self.meta['num_frames']} frames; the scene folder is incomplete"
            )
        self._shared_k = self.path / "intrinsic" / "intrinsic_color.txt"

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __repr__(self) -> str:
        return f"SceneFolder({str(self.path)!r}, frames={len(self.frame_ids)})"

    def intrinsics(self, frame_id: int) -> np.ndarray:
        """(3, 3) K of one frame: `intrinsic/<i>.txt` if present, else the shared `intrinsic_color.txt`."""
        path = self.path / "intrinsic" / f"{frame_id}.txt"
        if not path.is_file() and self._shared_k.is_file():
            path = self._shared_k
        k = read_matrix_txt(path)[:3, :3]
        check_intrinsics(k, path)
        return k

    def pose(self, frame_id: int) -> np.ndarray:
        path = self.path / "pose" / f"{frame_id}.txt"
        pose = read_matrix_txt(path)
        check_pose(pose, path)
        return pose

    def _labels(self, folder: str, frame_id: int, shape: tuple[int, int]) -> tuple[np.ndarray, Path]:
        path = self.path / folder / f"{frame_id}.png"
        array = read_uint_png(path)
        if array.shape != shape:
            raise UserError(
                f"{path} is {array.shape[1]}x{array.shape[0]} but the colour image is {shape[1]}x{shape[0]}"
            )
        return array, path

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        """Numpy arrays of one frame: rgb (H, W, 3) uint8, depth (H, W), intrinsics (3, 3), pose (4, 4),
        semantic and instance (H, W) int64."""
        if frame_id not in self.frame_ids:
            raise UserError(
                f"{self.path}: no frame {frame_id} (frames {self.frame_ids[0]}..{self.frame_ids[-1]})"
            )
        color_path = self.path / "color" / f"{frame_id}.{self.color_ext}"
        rgb = read_rgb(color_path)
        if (rgb.shape[1], rgb.shape[0]) != self.size:
            raise UserError(
                f"{color_path} is {rgb.shape[1]}x{rgb.shape[0]} but meta.json says "
                f"{self.size[0]}x{self.size[1]}"
            )
        shape = rgb.shape[:2]
        depth_path = self.path / "depth" / f"{frame_id}.png"
        depth = read_depth_png(depth_path, self.depth_scale)
        if depth.shape != shape:
            raise UserError(
                f"{depth_path} is {depth.shape[1]}x{depth.shape[0]} but {color_path} is {shape[1]}x{shape[0]}"
            )
        label, label_path = self._labels("label", frame_id, shape)
        semantic = label - self.label_offset
        if semantic.max(initial=-1) >= len(self.class_names):
            raise UserError(
                f"{label_path}: label {int(label.max())} is outside the {len(self.class_names)} classes"
            )
        semantic[semantic < 0] = -1
        instance, instance_path = self._labels("instance", frame_id, shape)
        unknown = set(np.unique(instance).tolist()) - set(self.instance_classes) - {0}
        if unknown:
            raise UserError(
                f"{instance_path}: instance ids {sorted(unknown)[:5]} are not listed in meta.json"
            )
        labelled = instance > 0
        if (self._instance_lookup[instance[labelled]] != semantic[labelled]).any():
            raise UserError(
                f"{instance_path} and {label_path} disagree: some instance pixels carry another semantic "
                "label than their class in meta.json 'instances'; the scene folder is inconsistent"
            )
        return {
            "rgb": rgb,
            "depth": depth,
            "intrinsics": self.intrinsics(frame_id),
            "pose": self.pose(frame_id),
            "semantic": semantic,
            "instance": instance,
        }

    def read(self, frame_ids: Sequence[int] | None = None) -> dict:
        """Sample dict (see `pano3d.data.sample`) of the given frames (default: all), in that order."""
        ids = self.frame_ids if frame_ids is None else [int(i) for i in frame_ids]
        if not ids:
            raise UserError(f"{self.path}: no frames requested")
        frames = [self.read_frame(i) for i in ids]
        return make_sample(
            np.stack([f["rgb"] for f in frames]),
            np.stack([f["depth"] for f in frames]),
            np.stack([f["intrinsics"] for f in frames]),
            np.stack([f["pose"] for f in frames]),
            np.stack([f["semantic"] for f in frames]),
            np.stack([f["instance"] for f in frames]),
            self.class_names,
            self.thing_classes,
            self.name,
            ids,
        )

    def read_mesh(self) -> LabelledMesh:
        """The labelled scene mesh (`<scene>_vh_clean_2.labels.ply`)."""
        if not self.meta.get("mesh"):
            raise UserError(f"{self.path}: this scene was written without a mesh")
        path = self.path / self.meta["mesh"]
        fields, faces = read_ply(path)
        for key in ("red", "green", "blue", "label", "instance"):
            if key not in fields:
                raise UserError(f"{path}: PLY vertex property '{key}' is missing")
        semantic = fields["label"].astype(np.int64) - self.label_offset
        semantic[semantic < 0] = -1
        return LabelledMesh(
            vertices=np.stack([fields["x"], fields["y"], fields["z"]], axis=1).astype(np.float32),
            faces=faces,
            colors=np.stack([fields["red"], fields["green"], fields["blue"]], axis=1).astype(np.uint8),
            semantic=semantic,
            instance=fields["instance"].astype(np.int64),
        )


def read_sequence(path: str | Path, frame_ids: Sequence[int] | None = None) -> dict:
    """Sample dict of `frame_ids` (default: all) of the scene folder at `path`."""
    return SceneFolder(path).read(frame_ids)


def list_scene_folders(root: str | Path) -> list[Path]:
    """Scene folders (those with a meta.json) directly under `root`, sorted by name; [] if none."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder {root} does not exist; generate scenes with 'pano3d synth {root}'")
    return sorted(
        p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / "meta.json").is_file()
    )
