"""Frame lists of the ScanNet++ layouts that public tools write (used by `scannetpp.py`).

Each builder returns `FrameRecord`s: image, depth and label paths, the camera-to-world pose (OpenCV axes,
**world frame of the mesh** `scans/mesh_aligned_0.05.ply`) and K in our pixel convention (centre of the
first pixel at (0, 0)). COLMAP and nerfstudio put it at (0.5, 0.5), so their cx, cy lose 0.5.

* `nerfstudio`: the toolkit's nerfstudio export (`dslr/nerfstudio/transforms_undistorted.json` after
  `dslr/undistort.py`, or `iphone/nerfstudio/transforms.json`); `common/utils/nerfstudio.py` turns the
  COLMAP pose into OpenGL axes *and* swaps the world axes (rows x <-> y, z negated), which is undone here.
* `panst3r`: PanSt3R's `tools/preprocess_scannetpp.py` (naver/panst3r @ 0253909): per scene
  `scene_metadata.npz` (`trajectories` c2w OpenCV mesh frame, `intrinsics` COLMAP convention, `images`
  names without extension), `images/<name>.jpg`, `depth/<name>.png` (uint16 mm rendered from the mesh,
  0 = invalid), `panoptic/<name>.png` (id = R + 256 G + 256² B = instance * cls_sep + class, 0 = none).
* `toolkit` (iPhone): the official toolkit (scannetpp/scannetpp @ f3b4712): `iphone/rgb/<frame>.jpg`,
  `iphone/colmap/{cameras,images}.txt` (world-to-camera, mesh frame), depth of `common/render.py` in
  `iphone/render_depth/<frame>.png` (uint16 mm), and the 2D semantics step `semantic/prep/semantics_2d.py`:
  `<semantics_root>/obj_ids/<scene>/<image name>.pth` (per-pixel `objectId` of `scans/segments_anno.json`,
  0 = none; a pickled numpy array, loaded with torch's weights-only unpickler and a numpy allow-list, or
  a `.npy`) and, when it was asked for, `<semantics_root>/semantics/<scene>/<image name>.png` (top-100
  index, 255 = ignore). Without `semantics/` the classes come from the object labels in
  `segments_anno.json`, as that step computes them (a label outside the top-100 list is ignored).
  The toolkit's DSLR outputs are not read: its rendered depth is in the distorted fisheye image while its
  2D semantics are in an undistorted image whose K is not written to disk.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pano3d.data.io import read_rgb, read_uint_png
from pano3d.data.real.frames import OPENGL_TO_OPENCV
from pano3d.errors import UserError

# nerfstudio export of the toolkit: world_ns = NS_WORLD @ world_mesh (its own inverse)
NS_WORLD = np.array([[0.0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])
COLMAP_TO_OURS = 0.5  # subtract from cx, cy
IGNORE = 255  # semantics_2d ignore label


@dataclass
class FrameRecord:
    """One frame of a layout; `labels()` -> (semantic (H, W) class index, -1 = ignore, instance (H, W))."""

    name: str
    image: Path
    depth: Path
    pose: np.ndarray  # (4, 4) c2w, OpenCV axes, mesh world frame
    intrinsics: np.ndarray  # (3, 3), for images of `size`
    size: tuple[int, int]  # (height, width) of the calibration, (0, 0) if unknown
    labels: Callable[[], tuple[np.ndarray, np.ndarray]]


def colmap_to_ours(k: np.ndarray) -> np.ndarray:
    out = np.array(k, np.float64)
    out[0, 2] -= COLMAP_TO_OURS
    out[1, 2] -= COLMAP_TO_OURS
    return out


def nerfstudio_pose(transform_matrix: np.ndarray) -> np.ndarray:
    """c2w of the toolkit's nerfstudio JSON (OpenGL axes, swapped world) -> OpenCV c2w in the mesh frame."""
    return NS_WORLD @ np.asarray(transform_matrix, np.float64) @ OPENGL_TO_OPENCV


def decode_panoptic(rgb: np.ndarray, num_classes: int, cls_sep: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 panoptic PNG -> semantic (H, W) int64 (-1 = ignore), instance (H, W) int64.
    id = R + 256 G + 256² B = instance * cls_sep + class; id 0 (no annotation) and classes >= num_classes
    are ignored."""
    channels = rgb.astype(np.int64)
    panoptic = channels[..., 0] + 256 * channels[..., 1] + 65536 * channels[..., 2]
    semantic = panoptic % cls_sep
    semantic[(semantic >= num_classes) | (panoptic == 0)] = -1
    return semantic, np.where(semantic >= 0, panoptic // cls_sep, 0)


# ---------------------------------------------------------------- PanSt3R


def panst3r_frames(scene_dir: Path, device: str, num_classes: int) -> list[FrameRecord]:
    path = scene_dir / "scene_metadata.npz"
    try:
        with np.load(path, allow_pickle=False) as meta:
            poses, ks, names = meta["trajectories"], meta["intrinsics"], meta["images"]
            cls_sep = int(meta["cls_sep"]) if "cls_sep" in meta.files else 256
    except FileNotFoundError:
        raise UserError(f"missing file {path}; not a PanSt3R-preprocessed ScanNet++ scene") from None
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: not PanSt3R's scene_metadata.npz ({exc})") from None
    if not (len(poses) == len(ks) == len(names)) or poses.shape[1:] != (4, 4) or ks.shape[1:] != (3, 3):
        raise UserError(f"{path}: trajectories (N, 4, 4), intrinsics (N, 3, 3) and images (N,) must agree")
    pattern = re.compile(r"^DSC\d+$" if device == "dslr" else r"^frame_\d+$")
    records = []
    for name, pose, k in zip(names.tolist(), poses, ks):
        if not pattern.match(str(name)):
            continue
        panoptic = scene_dir / "panoptic" / f"{name}.png"

        def labels(panoptic=panoptic):
            return decode_panoptic(read_rgb(panoptic), num_classes, cls_sep)

        records.append(FrameRecord(
            str(name), scene_dir / "images" / f"{name}.jpg", scene_dir / "depth" / f"{name}.png",
            np.asarray(pose, np.float64), colmap_to_ours(k), (0, 0), labels,
        ))  # fmt: skip
    return sorted(records, key=lambda r: r.name)


# ---------------------------------------------------------------- official toolkit (iPhone)


def _colmap_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise UserError(f"missing file {path}; the ScanNet++ download is incomplete")
    return [line for line in path.read_text(encoding="utf-8").splitlines() if not line.startswith("#")]


def read_colmap_camera(path: Path) -> tuple[np.ndarray, tuple[int, int], str]:
    """The single camera of `cameras.txt`: (K (3, 3) COLMAP convention, (height, width), model)."""
    lines = [line.split() for line in _colmap_lines(path) if line.strip()]
    if len(lines) != 1:
        raise UserError(f"{path}: expected exactly one camera, got {len(lines)}")
    try:
        model, width, height = lines[0][1], int(lines[0][2]), int(lines[0][3])
        params = [float(v) for v in lines[0][4:]]
    except (IndexError, ValueError):
        raise UserError(f"{path}: not a COLMAP cameras.txt line") from None
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") and len(params) >= 3:
        fx = fy = params[0]
        cx, cy = params[1], params[2]
    elif model in ("PINHOLE", "OPENCV", "FULL_OPENCV") and len(params) >= 4:
        fx, fy, cx, cy = params[:4]
    else:
        raise UserError(f"{path}: camera model {model} is not supported (a pinhole-like model is needed)")
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), (height, width), model


def read_colmap_poses(path: Path) -> dict[str, np.ndarray]:
    """`images.txt` -> {image name: c2w (4, 4)} (COLMAP stores world-to-camera, OpenCV axes)."""
    lines = _colmap_lines(path)
    poses = {}
    for line in lines[0::2]:
        parts = line.split()
        if not parts:
            continue
        try:
            qw, qx, qy, qz, tx, ty, tz = map(float, parts[1:8])
            name = parts[9]
        except (IndexError, ValueError):
            raise UserError(f"{path}: not a COLMAP images.txt line: {line[:80]!r}") from None
        w2c = np.eye(4)
        w2c[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
        w2c[:3, 3] = (tx, ty, tz)
        poses[name] = np.linalg.inv(w2c)
    return poses


def load_obj_ids(path: Path) -> np.ndarray:
    """Per-pixel object ids of the toolkit's 2D semantics step: `.pth` (torch.save of a numpy integer array,
    weights-only load with a numpy allow-list) or `.npy` (no pickle)."""
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    import torch

    allowed = [np.ndarray, np.dtype, *(type(np.dtype(t)) for t in (np.int16, np.int32, np.int64, np.uint8,
                                                                    np.uint16, np.uint32))]  # fmt: skip
    reconstruct = np._core.multiarray._reconstruct
    allowed += [reconstruct, (reconstruct, "numpy.core.multiarray._reconstruct")]
    try:
        with torch.serialization.safe_globals(allowed):
            array = torch.load(path, weights_only=True)
    except FileNotFoundError:
        raise UserError(f"missing file {path}; run the toolkit's semantics_2d step for this image") from None
    except Exception as exc:  # the weights-only unpickler refuses anything but integer numpy arrays
        raise UserError(f"{path}: not an object-id array ({str(exc).splitlines()[0]})") from None
    if isinstance(array, torch.Tensor):
        array = array.numpy()
    if not isinstance(array, np.ndarray) or array.ndim != 2 or array.dtype.kind not in "iu":
        raise UserError(f"{path}: expected a 2D integer array of object ids")
    return array


def object_classes(scene_dir: Path, class_names: tuple[str, ...]) -> dict[int, int]:
    """`scans/segments_anno.json`: objectId -> top-100 index (labels outside the list are absent)."""
    path = scene_dir / "scans" / "segments_anno.json"
    try:
        groups = json.loads(path.read_text(encoding="utf-8"))["segGroups"]
        index = {name: i for i, name in enumerate(class_names)}
        return {int(g["objectId"]): index[g["label"]] for g in groups if g["label"] in index}
    except FileNotFoundError:
        raise UserError(f"missing file {path}; needed for classes without the semantics/ images") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: not a ScanNet++ segments_anno.json ({exc})") from None


class _ToolkitLabels:
    """Labels of one toolkit image: semantics/ PNG if written, else object labels of segments_anno.json."""

    def __init__(self, scene_dir: Path, class_names: tuple[str, ...], cache: dict):
        self.scene_dir, self.class_names, self.cache = scene_dir, class_names, cache

    def object_lookup(self) -> np.ndarray:
        """objectId -> top-100 index (-1 = none / not a top-100 label), read once per scene."""
        if "lookup" not in self.cache:
            classes = object_classes(self.scene_dir, self.class_names)
            lookup = np.full(max(classes, default=0) + 1, -1, np.int64)
            for obj, cls in classes.items():
                lookup[obj] = cls
            self.cache["lookup"] = lookup
        return self.cache["lookup"]

    def __call__(self, obj_path: Path, semantic_png: Path) -> tuple[np.ndarray, np.ndarray]:
        obj_ids = load_obj_ids(obj_path).astype(np.int64)
        if semantic_png.is_file():
            raw = read_uint_png(semantic_png)
            semantic = np.where(raw < len(self.class_names), raw, -1)  # 255 = ignore
            if semantic.shape != obj_ids.shape:
                raise UserError(f"{semantic_png} and {obj_path} differ in size")
        else:
            lookup = self.object_lookup()
            known = (obj_ids > 0) & (obj_ids < len(lookup))
            semantic = np.where(known, lookup[np.where(known, obj_ids, 0)], -1)
        return semantic, np.where(semantic >= 0, np.maximum(obj_ids, 0), 0)


def toolkit_frames(
    scene_dir: Path, semantics_root: Path | None, class_names: tuple[str, ...]
) -> list[FrameRecord]:
    if semantics_root is None:
        raise UserError("ScanNet++ layout 'toolkit' needs 'semantics_root' (save_dir of semantics_2d)")
    semantics_root = Path(semantics_root)
    device_dir = scene_dir / "iphone"
    k, size, _ = read_colmap_camera(device_dir / "colmap" / "cameras.txt")
    poses = read_colmap_poses(device_dir / "colmap" / "images.txt")
    scene = scene_dir.name
    labels = _ToolkitLabels(scene_dir, class_names, {})
    records = []
    for name in sorted(poses):
        obj_path = semantics_root / "obj_ids" / scene / f"{name}.pth"
        if not obj_path.is_file():
            obj_path = semantics_root / "obj_ids" / scene / f"{name}.npy"
        if not obj_path.is_file():
            continue  # the semantics step keeps every 20th image only
        semantic_png = semantics_root / "semantics" / scene / f"{name}.png"
        base = Path(name).name
        records.append(FrameRecord(
            base, device_dir / "rgb" / base, device_dir / "render_depth" / f"{Path(base).stem}.png",
            poses[name], colmap_to_ours(k), size,
            lambda obj_path=obj_path, semantic_png=semantic_png: labels(obj_path, semantic_png),
        ))  # fmt: skip
    if not records:
        raise UserError(f"{semantics_root / 'obj_ids' / scene}: no object-id files for the COLMAP images")
    return records
