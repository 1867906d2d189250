"""The one reader of scene folders (layout in docs/data_format.md), for training and evaluation.

    files = SceneFiles("out/scene_0000")     # the frames and per-frame files, nothing validated
    files.read("3", ("depth", "intrinsics"))  # only the fields asked for
    scene = SceneFolder("out/scene_0000")     # training: validated sample dicts over SceneFiles
    sample = scene.read([0, 2, 4])           # the sample dict of `pano3d.data.sample`
    sample = read_sequence("out/scene_0000", [0, 2, 4])

`SceneFiles` is the one place that decides, for training (`SceneFolder`), evaluation
(`pano3d.eval.dataset_io.read_scene`) and `pano3d eval --model`:
- the frames: the stems of `depth/*.png`, numbers first in numeric order (`list_frames`);
- the depth scale: `depth_scale` of meta.json (the scene's, else its parent folder's), default 1000;
- the intrinsics of the depth grid (which every per-pixel array of a frame lives on):
  `intrinsic/<frame>.txt`, else the shared `intrinsic/intrinsic_depth.txt`, else
  `intrinsic/intrinsic_color.txt`;
- the colour file of a frame: `color/<frame>.<ext>`, ext from meta.json's `image_format`, else
  whichever of jpg / png exists.
Scene folders under a root are the sub-folders with a `depth/` folder (`list_scene_folders`).
Everything read is validated by its user; problems raise `UserError` naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pano3d.data.io import DEPTH_SCALE, read_matrix_txt, read_ply, read_rgb, read_uint_png
from pano3d.data.sample import make_sample
from pano3d.errors import UserError

REQUIRED_META_KEYS = ("class_names", "thing_classes", "instances", "width", "height", "num_frames")
FIELDS = ("rgb", "depth", "intrinsics", "pose", "label", "instance")


@dataclass
class LabelledMesh:
    """vertices (V, 3) float32; faces (T, 3) int64; colors (V, 3) uint8; semantic (V,) int64
    (-1 = unlabelled); instance (V,) int64 (0 = none)."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray


def frame_sort_key(stem: str):
    """Numbers first, in numeric order, then other names alphabetically."""
    return (0, int(stem), stem) if stem.isdigit() else (1, 0, stem)


def list_frames(scene_dir: str | Path) -> list[str]:
    """Frame names (stems of `depth/*.png`) of a scene folder, `frame_sort_key` order."""
    depth_dir = Path(scene_dir) / "depth"
    if not depth_dir.is_dir():
        raise UserError(f"missing folder {depth_dir}; {scene_dir} is not a scene folder")
    stems = sorted((p.stem for p in depth_dir.glob("*.png")), key=frame_sort_key)
    if not stems:
        raise UserError(f"{depth_dir} holds no .png depth maps")
    return stems


def is_scene_folder(path: Path) -> bool:
    return path.is_dir() and not path.name.startswith(".") and (path / "depth").is_dir()


def list_scene_folders(root: str | Path, include_root: bool = False) -> list[Path]:
    """Scene folders (folders with a `depth/` sub-folder) directly under `root`, sorted by name;
    `[root]` when `include_root` and `root` is itself one; [] if none."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder {root} does not exist; generate scenes with 'pano3d synth {root}'")
    if include_root and is_scene_folder(root):
        return [root]
    return sorted(p for p in root.iterdir() if is_scene_folder(p))


def read_meta(path: Path) -> dict:
    """A meta.json as a dict; UserError for invalid JSON or another JSON type."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: invalid JSON ({exc}); regenerate the scene") from None
    if not isinstance(meta, dict):
        raise UserError(f"{path}: expected a JSON object")
    return meta


class SceneFiles:
    """The frames of one scene folder and field-selective reads of their files (module doc).

    `frames`: frame names; `meta`: meta.json of the scene (else of its parent; {} without one),
    `meta_path` (None without one); `depth_scale`: PNG units per metre.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise UserError(f"scene folder {self.path} does not exist; generate one with 'pano3d synth'")
        candidates = (self.path / "meta.json", self.path.parent / "meta.json")
        self.meta_path = next((c for c in candidates if c.is_file()), None)
        self.meta = read_meta(self.meta_path) if self.meta_path else {}
        try:
            self.depth_scale = float(self.meta.get("depth_scale", DEPTH_SCALE))
        except (TypeError, ValueError):
            self.depth_scale = float("nan")
        if not self.depth_scale > 0:
            raise UserError(f"{self.meta_path}: 'depth_scale' must be a positive number (units per metre)")
        self.frames = list_frames(self.path)
        fmt = self.meta.get("image_format")
        self._color_exts = ("jpg",) if fmt == "jpg" else ("png",) if fmt == "png" else ("jpg", "png")

    def color_path(self, frame: str) -> Path:
        for ext in self._color_exts:
            path = self.path / "color" / f"{frame}.{ext}"
            if path.is_file():
                return path
        return self.path / "color" / f"{frame}.{self._color_exts[0]}"  # missing: the error names it

    def intrinsics_path(self, frame: str) -> Path:
        folder = self.path / "intrinsic"
        for path in (folder / f"{frame}.txt", folder / "intrinsic_depth.txt", folder / "intrinsic_color.txt"):
            if path.is_file():
                return path
        return folder / f"{frame}.txt"  # missing: the error names it

    def read(
        self, frame: str, fields: Sequence[str] = FIELDS, finite_pose: bool = False
    ) -> dict[str, np.ndarray]:
        """Arrays of one frame, only `fields` (of `FIELDS`): rgb (H, W, 3) uint8; depth (h, w) float64
        metres (0 = invalid); intrinsics (3, 3) of the depth grid; pose (4, 4) c2w (non-finite:
        lost tracking, an error with `finite_pose`); label, instance (h', w') int64 as stored
        (`instance` zeros of the label's shape when the folder has no `instance/`)."""
        unknown = set(fields) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown fields {sorted(unknown)}; fields are {FIELDS}")
        out: dict[str, np.ndarray] = {}
        if "rgb" in fields:
            out["rgb"] = read_rgb(self.color_path(frame))
        if "depth" in fields:
            out["depth"] = read_uint_png(self.path / "depth" / f"{frame}.png") / self.depth_scale
        if "intrinsics" in fields:
            out["intrinsics"] = read_matrix_txt(self.intrinsics_path(frame), shape=None)[:3, :3]
        if "pose" in fields:
            pose_path = self.path / "pose" / f"{frame}.txt"
            out["pose"] = read_matrix_txt(pose_path, allow_nonfinite=not finite_pose)
        if "label" in fields:
            out["label"] = read_uint_png(self.path / "label" / f"{frame}.png")
        if "instance" in fields:
            if (self.path / "instance").is_dir():
                out["instance"] = read_uint_png(self.path / "instance" / f"{frame}.png")
            else:
                label = out.get("label")
                if label is None:
                    label = read_uint_png(self.path / "label" / f"{frame}.png")
                out["instance"] = np.zeros(label.shape, np.int64)
        return out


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
    """One scene folder for training, over `SceneFiles`. `frame_ids` lists the frames on disk (integer
    names); `read(ids)` returns a validated sample dict."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise UserError(f"scene folder {self.path} does not exist; generate one with 'pano3d synth'")
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise UserError(f"missing file {meta_path}; {self.path} is not a pano3d scene folder")
        self.files = SceneFiles(self.path)
        self.meta = self.files.meta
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
        self.depth_scale = self.files.depth_scale
        self.size = (int(self.meta["width"]), int(self.meta["height"]))
        names = [n for n in self.files.frames if n.isdigit()]
        if len(names) != len(self.files.frames):
            raise UserError(f"{self.path / 'depth'}: training needs integer frame names (0.png, 1.png, ...)")
        self.frame_ids = [int(n) for n in names]
        if len(self.frame_ids) != int(self.meta["num_frames"]):
            absent = sorted(set(range(int(self.meta["num_frames"]))) - set(self.frame_ids))
            first = f"missing file {self.path / 'depth' / f'{absent[0]}.png'}; " if absent else ""
            raise UserError(
                f"{first}{self.path / 'depth'}: {len(self.frame_ids)} depth maps but meta.json says "
                f"{self.meta['num_frames']} frames; the scene folder is incomplete"
            )
        absent_rgb = [p for p in (self.files.color_path(str(i)) for i in self.frame_ids) if not p.is_file()]
        if absent_rgb:
            raise UserError(
                f"{self.path / 'color'}: {len(self.frame_ids) - len(absent_rgb)} colour images but meta.json "
                f"says {len(self.frame_ids)} frames (missing {absent_rgb[0].name}); the scene folder is "
                "incomplete"
            )

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __repr__(self) -> str:
        return f"SceneFolder({str(self.path)!r}, frames={len(self.frame_ids)})"

    def intrinsics(self, frame_id: int) -> np.ndarray:
        """(3, 3) K of one frame's depth grid (`SceneFiles.intrinsics_path`)."""
        k = self.files.read(str(frame_id), ("intrinsics",))["intrinsics"]
        check_intrinsics(k, self.files.intrinsics_path(str(frame_id)))
        return k

    def pose(self, frame_id: int) -> np.ndarray:
        pose = self.files.read(str(frame_id), ("pose",), finite_pose=True)["pose"]
        check_pose(pose, self.path / "pose" / f"{frame_id}.txt")
        return pose

    def _labels(self, array: np.ndarray, folder: str, frame_id: int, shape: tuple[int, int]) -> Path:
        path = self.path / folder / f"{frame_id}.png"
        if array.shape != shape:
            raise UserError(
                f"{path} is {array.shape[1]}x{array.shape[0]} but the colour image is {shape[1]}x{shape[0]}"
            )
        return path

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        """Numpy arrays of one frame: rgb (H, W, 3) uint8, depth (H, W) float32, intrinsics (3, 3),
        pose (4, 4), semantic and instance (H, W) int64."""
        if frame_id not in self.frame_ids:
            raise UserError(
                f"{self.path}: no frame {frame_id} (frames {self.frame_ids[0]}..{self.frame_ids[-1]})"
            )
        arrays = self.files.read(str(frame_id), ("rgb", "depth", "label", "instance"))
        color_path = self.files.color_path(str(frame_id))
        rgb = arrays["rgb"]
        if (rgb.shape[1], rgb.shape[0]) != self.size:
            raise UserError(
                f"{color_path} is {rgb.shape[1]}x{rgb.shape[0]} but meta.json says "
                f"{self.size[0]}x{self.size[1]}"
            )
        shape = rgb.shape[:2]
        depth_path = self.path / "depth" / f"{frame_id}.png"
        depth = arrays["depth"].astype(np.float32)
        if depth.shape != shape:
            raise UserError(
                f"{depth_path} is {depth.shape[1]}x{depth.shape[0]} but {color_path} is {shape[1]}x{shape[0]}"
            )
        label = arrays["label"]
        label_path = self._labels(label, "label", frame_id, shape)
        semantic = label - self.label_offset
        if semantic.max(initial=-1) >= len(self.class_names):
            raise UserError(
                f"{label_path}: label {int(label.max())} is outside the {len(self.class_names)} classes"
            )
        semantic[semantic < 0] = -1
        instance = arrays["instance"]
        instance_path = self._labels(instance, "instance", frame_id, shape)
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
