"""Procedural scenes in the ScanNet++ layouts that `pano3d.data.real.scannetpp` reads (`pano3d synth
--layout scannetpp | scannetpp-toolkit | scannetpp-nerfstudio`); split files in `OUT/splits/`.

* `scannetpp` (reader layout `panst3r`): PanSt3R's `tools/preprocess_scannetpp.py` output, one scene
  `OUT/<10 hex digits>/` with `scene_metadata.npz` (c2w, K in COLMAP's convention, names, cls_sep),
  `images/DSCxxxxx.jpg`, `depth/DSCxxxxx.png` (uint16 mm), `panoptic/DSCxxxxx.png` (id = R + 256 G +
  256² B = object id · 256 + top-100 index, 0 = none).
* `scannetpp-toolkit` (`toolkit`, iPhone): the official toolkit's `iphone/rgb/frame_XXXXXX.jpg`,
  `iphone/colmap/{cameras,images}.txt` (one PINHOLE camera, world-to-camera quaternions),
  `iphone/render_depth/frame_XXXXXX.png` (uint16 mm), `scans/segments_anno.json`, and the 2D semantics
  step's `OUT/semantic_2d/obj_ids/<scene>/<image>.pth` (torch.save of a numpy array of object ids) and
  `OUT/semantic_2d/semantics/<scene>/<image>.png` (top-100 index, 255 = ignore): `semantics_root:
  semantic_2d`. One K per scene: zooming frames are re-imaged as for ScanNet.
* `scannetpp-nerfstudio` (`nerfstudio`, DSLR): `dslr/undistorted_images/DSCxxxxx.JPG`,
  `dslr/nerfstudio/transforms_undistorted.json` (the toolkit's axes: OpenGL camera, world x <-> y, z
  negated; K per frame in COLMAP's convention), `dslr/undistorted_depths/DSCxxxxx.png` (uint16 mm) and
  `dslr/panoptic/DSCxxxxx.png` (PanSt3R's encoding).

Classes map by name (`SCANNETPP_CLASSES`; a class outside the top 100, the rug, is unannotated).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pano3d.classes import load_class_set
from pano3d.data.io import write_jpeg, write_png
from pano3d.data.real.frames import OPENGL_TO_OPENCV
from pano3d.data.real.scannetpp_layouts import NS_WORLD
from pano3d.data.synth.classes import CLASS_NAMES
from pano3d.data.synth.generate import SceneData
from pano3d.data.synth.layouts import class_lookup, depth_mm, object_ids, shared_intrinsics_frames
from pano3d.utils.atomic import atomic_dir

# synth class -> ScanNet++ top-100 class name (None = not in the top 100: unannotated)
SCANNETPP_CLASSES: dict[str, str | None] = {
    **{name: name for name in CLASS_NAMES}, "rug": None, "lamp": "table lamp",
}
PANOPTIC_CLS_SEP = 256  # PanSt3R's default cls_sep
SEMANTICS_ROOT = "semantic_2d"  # where the toolkit layout's 2D semantics go, inside OUT


def top100(scene: SceneData) -> tuple[np.ndarray, np.ndarray]:
    """(semantic (F, H, W) top-100 index, -1 = none; object ids (F, H, W), 0 where unannotated)."""
    names = load_class_set("scannetpp100").names
    index = class_lookup([names.index(n) if (n := SCANNETPP_CLASSES[c]) else -1 for c in scene.class_names])
    index[-1] = -1  # unlabelled stays unlabelled
    semantic = index[scene.semantic]
    return semantic, np.where(semantic >= 0, object_ids(scene), 0)


def panoptic_rgb(semantic: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """(H, W) top-100 index (-1 = none) and object id -> PanSt3R's id2rgb of object * 256 + class."""
    ids = np.where(semantic >= 0, objects * PANOPTIC_CLS_SEP + semantic, 0).astype(np.int64)
    return np.stack([ids % 256, ids // 256 % 256, ids // 65536], axis=-1).astype(np.uint8)


def _colmap_k(k: np.ndarray) -> np.ndarray:
    out = np.array(k, np.float64)
    out[..., :2, 2] += 0.5  # COLMAP / nerfstudio: first pixel centre at (0.5, 0.5)
    return out


def write_panst3r_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as PanSt3R's preprocessed ScanNet++ DSLR scene (`scene_metadata.npz` ...), atomically."""
    semantic, objects = top100(scene)
    stems = [f"DSC{i:05d}" for i in range(len(scene.images))]
    with atomic_dir(folder) as tmp:
        for sub in ("images", "depth", "panoptic"):
            (tmp / sub).mkdir()
        for i, stem in enumerate(stems):
            write_jpeg(tmp / "images" / f"{stem}.jpg", scene.images[i], jpeg_quality)
            write_png(tmp / "depth" / f"{stem}.png", depth_mm(scene.depth[i]))
            write_png(tmp / "panoptic" / f"{stem}.png", panoptic_rgb(semantic[i], objects[i]))
        np.savez(
            tmp / "scene_metadata.npz", trajectories=scene.camera_poses.astype(np.float64),
            intrinsics=_colmap_k(scene.intrinsics), images=np.array(stems), pairs=np.zeros((0, 3)),
            cls_sep=PANOPTIC_CLS_SEP,
        )  # fmt: skip
    return Path(folder)


def write_nerfstudio_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as the toolkit's undistorted DSLR nerfstudio export + depth and panoptic PNGs, atomically."""
    semantic, objects = top100(scene)
    frames, (height, width) = [], scene.depth.shape[1:]
    with atomic_dir(folder) as tmp:
        dslr = tmp / "dslr"
        for sub in ("undistorted_images", "undistorted_depths", "panoptic", "nerfstudio"):
            (dslr / sub).mkdir(parents=True)
        for i in range(len(scene.images)):
            stem = f"DSC{i:05d}"
            write_jpeg(dslr / "undistorted_images" / f"{stem}.JPG", scene.images[i], jpeg_quality)
            write_png(dslr / "undistorted_depths" / f"{stem}.png", depth_mm(scene.depth[i]))
            write_png(dslr / "panoptic" / f"{stem}.png", panoptic_rgb(semantic[i], objects[i]))
            k = _colmap_k(scene.intrinsics[i])
            matrix = NS_WORLD @ scene.camera_poses[i] @ OPENGL_TO_OPENCV  # both are their own inverse
            frames.append({"file_path": f"{stem}.JPG", "transform_matrix": matrix.tolist(), "is_bad": False,
                           "fl_x": k[0, 0], "fl_y": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]})  # fmt: skip
        meta = {"camera_model": "PINHOLE", "w": int(width), "h": int(height), "frames": frames}
        text = json.dumps(meta, indent=2)
        (dslr / "nerfstudio" / "transforms_undistorted.json").write_text(text + "\n", encoding="utf-8")
    return Path(folder)


def write_toolkit_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as the official toolkit's iPhone data (+ its 2D semantics under `OUT/semantic_2d/`,
    written next to the scene folder), atomically per folder."""
    import torch

    folder = Path(folder)
    k, maps = shared_intrinsics_frames(scene)
    semantic, objects = top100(scene)
    stems = [f"frame_{10 * i:06d}" for i in range(len(scene.images))]
    names = load_class_set("scannetpp100").names
    semantics = folder.parent / SEMANTICS_ROOT
    with atomic_dir(folder) as tmp:
        iphone = tmp / "iphone"
        for sub in ("rgb", "colmap", "render_depth"):
            (iphone / sub).mkdir(parents=True)
        fx, fy, cx, cy = (float(v) for v in _colmap_k(k)[[0, 1, 0, 1], [0, 1, 2, 2]])
        height, width = scene.depth.shape[1:]
        camera = f"1 PINHOLE {width} {height} {fx!r} {fy!r} {cx!r} {cy!r}"
        header = "# Camera list with one line of data per camera:"
        (iphone / "colmap" / "cameras.txt").write_text(f"{header}\n{camera}\n")
        lines = ["# Image list with two lines of data per image:"]
        for i, stem in enumerate(stems):
            w2c = np.linalg.inv(scene.camera_poses[i])
            qx, qy, qz, qw = Rotation.from_matrix(w2c[:3, :3]).as_quat()
            t = w2c[:3, 3]
            values = " ".join(repr(float(v)) for v in (qw, qx, qy, qz, *t))
            lines += [f"{i + 1} {values} 1 {stem}.jpg", ""]
            write_jpeg(iphone / "rgb" / f"{stem}.jpg", maps[i]["rgb"], jpeg_quality)
            write_png(iphone / "render_depth" / f"{stem}.png", depth_mm(maps[i]["depth"]))
        (iphone / "colmap" / "images.txt").write_text("\n".join(lines) + "\n")
        labelled = objects > 0
        pairs = np.unique(np.stack([objects[labelled], semantic[labelled]]), axis=1).T  # (object, class)
        groups = [{"objectId": int(o), "label": names[int(c)], "segments": []} for o, c in pairs]
        anno = {"segGroups": groups}
        (tmp / "scans").mkdir()
        (tmp / "scans" / "segments_anno.json").write_text(json.dumps(anno) + "\n", encoding="utf-8")
    index = class_lookup([names.index(n) if (n := SCANNETPP_CLASSES[c]) else -1 for c in scene.class_names])
    index[-1] = -1
    for sub in ("obj_ids", "semantics"):
        (semantics / sub).mkdir(parents=True, exist_ok=True)
    for sub, write in (("obj_ids", _write_obj_ids), ("semantics", _write_semantics)):
        with atomic_dir(semantics / sub / folder.name) as tmp:
            for i, stem in enumerate(stems):
                write(tmp / f"{stem}.jpg", maps[i], index, torch)
    return folder


def _write_obj_ids(path: Path, frame: dict, index: np.ndarray, torch) -> None:
    """Object ids of the labelled top-100 pixels (0 elsewhere), as the semantics step's torch.save."""
    objects = np.where(index[frame["semantic"]] >= 0, frame["objects"], 0).astype(np.int32)
    torch.save(objects, path.with_name(path.name + ".pth"))


def _write_semantics(path: Path, frame: dict, index: np.ndarray, torch) -> None:
    semantic = index[frame["semantic"]]
    write_png(path.with_name(path.name + ".png"), np.where(semantic >= 0, semantic, 255).astype(np.uint8))
