"""ScanNet / ScanNet200 scenes: SensReader exports with the 2D label images, or the benchmark's 25k subset.

Layout `sensreader` (ScanNet's SensReader `--export_*` plus `<scan>_2d-label-filt.zip` and
`<scan>_2d-instance-filt.zip` unzipped) of one scene folder (`<root>/scene0000_00/`):

    color/<i>.jpg                 1296×968 RGB
    depth/<i>.png                 640×480 uint16 millimetres, 0 = invalid
    pose/<i>.txt                  4×4 camera-to-world (OpenCV axes); -inf rows = tracking lost
    intrinsic/intrinsic_color.txt 4×4, K in the top-left (colour resolution)
    intrinsic/intrinsic_depth.txt 4×4, K in the top-left (depth resolution)
    label-filt/<i>.png            uint16 raw ScanNet category ids (or NYU40 ids), 0 = unannotated
    instance-filt/<i>.png         object ids, consistent over the scene, 0 = none

Layout `frames_25k` (`scannet_frames_25k.zip` of the ScanNet download, every 100th frame, made with
`BenchmarkScripts/2d_helpers` @ 3830fce7), names zero-padded to 6 digits:

    color/<iiiiii>.jpg            RGB
    depth/<iiiiii>.png            uint16 millimetres, 0 = invalid
    pose/<iiiiii>.txt             4×4 camera-to-world (OpenCV axes); -inf = tracking lost
    intrinsics_color.txt          4×4, K in the top-left (of the stored colour images)
    intrinsics_depth.txt          4×4, K in the top-left (depth resolution)
    label/<iiiiii>.png            uint8 NYU40 ids (`convert_scannet_label_image.py`), 0 = unannotated
    instance/<iiiiii>.png         uint16 NYU40 id * 1000 + k, k counting the objects of that label *in this
                                  frame* (`convert_scannet_instance_image.py`): ids are frame-local

`layout: auto` picks `frames_25k` when a scene has `label/` and `intrinsics_depth.txt`. The 25k labels
are NYU40, so they give ScanNet20 only (ScanNet200 needs the raw ids of `label-filt/`), and its instance
ids do not match across frames (scene-level PQ needs the SensReader layout). Its frames are already 100
apart: use `frame_step: 1`.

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
from pano3d.data.real.frames import RealScene, map_labels, read_pose_or_none, resize_rgb, scene_folders
from pano3d.data.real.labels import scannet_lookup
from pano3d.errors import UserError
from pano3d.geometry.arrays import nearest_resize as resize_nearest


@dataclass(frozen=True)
class ScanNetLayout:
    """Relative paths of one scene layout; `{}` is the frame stem."""

    name: str
    folders: tuple[str, ...]
    label: str
    instance: str
    intrinsic_depth: str
    intrinsic_color: str
    stem: str  # format of a frame number


LAYOUTS = {
    "sensreader": ScanNetLayout(
        "sensreader", ("color", "depth", "pose", "intrinsic", "label-filt", "instance-filt"),
        "label-filt/{}.png", "instance-filt/{}.png", "intrinsic/intrinsic_depth.txt",
        "intrinsic/intrinsic_color.txt", "{:d}",
    ),
    "frames_25k": ScanNetLayout(
        "frames_25k", ("color", "depth", "pose", "label", "instance"), "label/{}.png", "instance/{}.png",
        "intrinsics_depth.txt", "intrinsics_color.txt", "{:06d}",
    ),
}  # fmt: skip
INSTANCE_DIVISOR_25K = 1000  # 2d_helpers/convert_scannet_instance_image.py: label * 1000 + k


def detect_layout(path: Path) -> str:
    """'frames_25k' if the scene folder looks like the 25k subset, else 'sensreader'."""
    is_25k = (path / "label").is_dir() and (path / "intrinsics_depth.txt").is_file()
    return "frames_25k" if is_25k else "sensreader"


def decode_instance_25k(encoded: np.ndarray) -> np.ndarray:
    """25k instance image (H, W) -> ids (H, W): the encoded value where it names an object of a labelled
    class (label > 0 and k > 0), else 0. Ids are unique within the frame only."""
    encoded = np.asarray(encoded, np.int64)
    label, k = encoded // INSTANCE_DIVISOR_25K, encoded % INSTANCE_DIVISOR_25K
    return np.where((label > 0) & (k > 0), encoded, 0)


@dataclass
class ScanNetConfig:
    classes: Literal["scannet20", "scannet200"] = "scannet20"
    layout: Literal["auto", "sensreader", "frames_25k"] = "auto"
    label_source: Literal["raw", "nyu40"] = "raw"  # ids stored in label-filt/
    label_map_tsv: Path | None = None  # scannetv2-labels.combined.tsv (raw ids -> ScanNet20)
    frame_step: int = 20
    resolution: Literal["depth", "color"] = "depth"
    depth_scale: float = 1000.0  # depth PNG units per metre

    def validate(self) -> None:
        if self.frame_step < 1 or self.depth_scale <= 0:
            raise UserError("ScanNet config: needs frame_step >= 1 and depth_scale > 0")


class ScanNetScene(RealScene):
    """One exported scene; a `SceneSource` for `pano3d.data.dataset.SequenceDataset`."""

    def __init__(
        self, path: str | Path, cfg: ScanNetConfig, class_set: ClassSet, lookup: np.ndarray,
        layout: ScanNetLayout = LAYOUTS["sensreader"],
    ):  # fmt: skip
        self.path = Path(path)
        self.name = self.path.name
        self.cfg = cfg
        self.class_set = class_set
        self.lookup = lookup
        self.layout = layout
        for folder in layout.folders:
            if not (self.path / folder).is_dir():
                raise UserError(f"missing folder {self.path / folder}; not a ScanNet {layout.name} scene")

    @cached_property
    def frame_ids(self) -> list[int]:
        """Every `frame_step`-th colour frame whose pose is valid (poses read once, lazily)."""
        stems = sorted(int(p.stem) for p in (self.path / "color").glob("*.jpg") if p.stem.isdigit())
        kept = [i for i in stems[:: self.cfg.frame_step] if read_pose_or_none(self._pose_path(i)) is not None]
        if not kept:
            raise UserError(f"{self.path}: no frames with a valid pose (color/*.jpg, pose/*.txt)")
        return kept

    def _stem(self, frame_id: int) -> str:
        return self.layout.stem.format(frame_id)

    def _pose_path(self, frame_id: int) -> Path:
        return self.path / "pose" / f"{self._stem(frame_id)}.txt"

    @cached_property
    def _intrinsics(self) -> np.ndarray:
        name = self.layout.intrinsic_depth if self.cfg.resolution == "depth" else self.layout.intrinsic_color
        return read_matrix_txt(self.path / name)[:3, :3]

    def read_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        """rgb (H, W, 3) uint8, depth (H, W) m, intrinsics (3, 3), pose (4, 4), semantic / instance (H, W)."""
        stem = self._stem(frame_id)
        rgb = read_rgb(self.path / "color" / f"{stem}.jpg")
        depth = read_depth_png(self.path / "depth" / f"{stem}.png", self.cfg.depth_scale)
        size = depth.shape if self.cfg.resolution == "depth" else rgb.shape[:2]
        label_path = self.path / self.layout.label.format(stem)
        semantic = map_labels(resize_nearest(read_uint_png(label_path), size), self.lookup, label_path)
        instance = read_uint_png(self.path / self.layout.instance.format(stem))
        if self.layout.name == "frames_25k":
            instance = decode_instance_25k(instance)
        instance = resize_nearest(instance, size)
        pose = read_pose_or_none(self._pose_path(frame_id))
        if pose is None:
            raise UserError(f"{self._pose_path(frame_id)}: tracking lost (non-finite pose); skip this frame")
        return self.frame(
            resize_rgb(rgb, size), resize_nearest(depth, size), self._intrinsics, pose, semantic, instance
        )


def scannet_scenes(
    root: str | Path, cfg: ScanNetConfig, scene_names: Sequence[str] | None = None
) -> list[ScanNetScene]:
    """The scenes under `root` (all `scene*` folders, or `scene_names` e.g. from scannetv2_train.txt)."""
    paths = scene_folders(root, "ScanNet", scene_names, lambda p: p.name.startswith("scene"))
    root = Path(root)
    class_set = load_class_set(cfg.classes)
    missing = [p.name for p in paths if not p.is_dir()]
    if missing:
        raise UserError(f"{root}: scenes {missing[:3]} of the split list are missing")
    if not paths:
        raise UserError(f"{root} holds no scene* folders (ScanNet SensReader exports)")
    lookups: dict[str, np.ndarray] = {}

    def scene(path: Path) -> ScanNetScene:
        layout = LAYOUTS[detect_layout(path) if cfg.layout == "auto" else cfg.layout]
        if layout.name not in lookups:
            if layout.name == "frames_25k" and class_set.name == "scannet200":
                raise UserError(f"{path}: the 25k subset stores NYU40 labels, which cannot give ScanNet200")
            source = "nyu40" if layout.name == "frames_25k" else cfg.label_source
            lookups[layout.name] = scannet_lookup(class_set, source, cfg.label_map_tsv)
        return ScanNetScene(path, cfg, class_set, lookups[layout.name], layout)

    return [scene(p) for p in paths]
