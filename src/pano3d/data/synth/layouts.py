"""Procedural scenes written in the official layouts that `pano3d.data.real` reads (`pano3d synth
--layout scannet | scannetpp`), so every recipe has a dataset it can run on without a download.

* `scannet`: ScanNet's SensReader export with the 2D label images of one scene `OUT/sceneXXXX_00/`
  (`color/<i>.jpg`, `depth/<i>.png` uint16 mm, `pose/<i>.txt`, `intrinsic/intrinsic_{color,depth}.txt`,
  `label-filt/<i>.png` raw ScanNet category ids, `instance-filt/<i>.png` object ids); at `OUT/` the
  split files `scannetv2_train.txt` / `scannetv2_val.txt` and `scannetv2-labels.combined.tsv` (the rows of
  the procedural classes: raw id -> NYU40 id). ScanNet shares one K per scene: frames of a scene that
  zooms are resampled to its longest focal length (a centred magnification, so no pixel is invented).
* `scannetpp`: PanSt3R's ScanNet++ preprocessing of one scene `OUT/<10 hex digits>/`
  (`scene_metadata.npz`, `images/DSCxxxxx.jpg`, `depth/DSCxxxxx.png` uint16 mm, `panoptic/DSCxxxxx.png`
  with id = R + 256 G + 256² B = instance * 256 + top-100 class, 0 = none); the split files
  `OUT/splits/nvs_sem_train.txt` / `nvs_sem_val.txt`.

The procedural classes map to the dataset's own by name (`SCANNET_CLASSES`, `SCANNETPP_CLASSES`); a class
without a counterpart (the rug in ScanNet++'s top-100) is written as unannotated. Stuff pixels get an
object id too (one per stuff class and scene), as in the real annotations, where every segment belongs
to an object; the readers keep instance ids for thing classes only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pano3d.classes import load_class_set
from pano3d.data.io import DEPTH_SCALE, write_jpeg, write_matrix_txt, write_png
from pano3d.data.synth.classes import CLASS_NAMES
from pano3d.data.synth.generate import SceneData
from pano3d.utils.atomic import atomic_dir, atomic_write_text

LAYOUTS = ("pano3d", "scannet", "scannetpp")
# synth class -> (raw ScanNet category id, raw name, NYU40 id, NYU40 name); raw ids / names are ScanNet200's
SCANNET_CLASSES: dict[str, tuple[int, str, int, str]] = {
    "wall": (1, "wall", 1, "wall"), "floor": (3, "floor", 2, "floor"),
    "ceiling": (41, "ceiling", 22, "ceiling"), "window": (16, "window", 9, "window"),
    "door": (5, "door", 8, "door"), "rug": (140, "mat", 20, "floor mat"), "chair": (2, "chair", 5, "chair"),
    "table": (4, "table", 7, "table"), "sofa": (6, "couch", 6, "sofa"), "bed": (11, "bed", 4, "bed"),
    "cabinet": (7, "cabinet", 3, "cabinet"), "shelf": (8, "shelf", 15, "shelves"),
    "lamp": (28, "lamp", 35, "lamp"), "box": (26, "box", 29, "box"),
    "monitor": (19, "monitor", 40, "otherprop"), "plant": (40, "plant", 40, "otherprop"),
    "toilet": (17, "toilet", 33, "toilet"), "sink": (14, "sink", 34, "sink"),
}  # fmt: skip
# synth class -> ScanNet++ top-100 class name (None = not in the top 100: unannotated)
SCANNETPP_CLASSES: dict[str, str | None] = {
    **{name: name for name in CLASS_NAMES}, "rug": None, "lamp": "table lamp",
}
TSV_HEADER = "id\traw_category\tcategory\tcount\tnyu40id\tnyu40class\n"
PANOPTIC_CLS_SEP = 256  # PanSt3R's default cls_sep


def scene_name(layout: str, index: int) -> str:
    """Folder name of scene `index`: ScanNet's `sceneXXXX_00`, ScanNet++'s 10 hex digits."""
    if layout == "scannet":
        return f"scene{index:04d}_00"
    if layout == "scannetpp":
        return f"{index:010x}"
    return f"scene_{index:04d}"


def object_ids(scene: SceneData) -> np.ndarray:
    """(F, H, W) object id of every labelled pixel: the thing's instance id, or one id per stuff class
    (above every thing id); 0 where unlabelled."""
    first_stuff = max(scene.instance_classes, default=0) + 1
    stuff = np.where(scene.semantic >= 0, first_stuff + scene.semantic, 0)
    return np.where(scene.instance > 0, scene.instance, stuff).astype(np.int64)


def _lookup(values: list[int]) -> np.ndarray:
    """synth index -> value, with index -1 (unlabelled) -> the last entry, 0."""
    return np.asarray([*values, 0], dtype=np.int64)


def shared_intrinsics_frames(scene: SceneData) -> tuple[np.ndarray, list[dict[str, np.ndarray]]]:
    """(K (3, 3) shared by all frames, per frame {rgb, depth, semantic, objects}) — frames whose focal
    length is shorter than the longest are magnified about their principal point to it (colour
    bilinear; depth, labels and object ids nearest: z-depth does not change with the focal length)."""
    objects = object_ids(scene)
    target = scene.intrinsics[int(np.argmax(scene.intrinsics[:, 0, 0]))]
    frames = []
    for i in range(len(scene.images)):
        maps = {"rgb": scene.images[i], "depth": scene.depth[i], "semantic": scene.semantic[i]}
        maps["objects"] = objects[i]
        if not np.allclose(scene.intrinsics[i], target):
            maps = _resample_to(maps, scene.intrinsics[i], target)
        frames.append(maps)
    return target, frames


def _resample_to(maps: dict[str, np.ndarray], k_from: np.ndarray, k_to: np.ndarray) -> dict[str, np.ndarray]:
    """Re-image one frame with intrinsics `k_to` (same camera centre and axes): output pixel p reads the
    input at K_from K_to⁻¹ p (pixel centres at integer coordinates)."""
    height, width = maps["depth"].shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.linalg.inv(k_to) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    source = k_from @ rays
    su = np.clip(source[0] / source[2], 0, width - 1).reshape(height, width)
    sv = np.clip(source[1] / source[2], 0, height - 1).reshape(height, width)
    nearest = (np.rint(sv).astype(int), np.rint(su).astype(int))
    out = {key: maps[key][nearest] for key in ("depth", "semantic", "objects")}
    u0, v0 = np.floor(su).astype(int), np.floor(sv).astype(int)
    u1, v1 = np.minimum(u0 + 1, width - 1), np.minimum(v0 + 1, height - 1)
    fu, fv = (su - u0)[..., None], (sv - v0)[..., None]
    rgb = maps["rgb"].astype(np.float64)
    top = rgb[v0, u0] * (1 - fu) + rgb[v0, u1] * fu
    bottom = rgb[v1, u0] * (1 - fu) + rgb[v1, u1] * fu
    out["rgb"] = np.clip(np.rint(top * (1 - fv) + bottom * fv), 0, 255).astype(np.uint8)
    return out


def _depth_mm(depth: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def _k4(k: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = k
    return out


def write_scannet_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as a ScanNet SensReader export with `label-filt/` / `instance-filt/`, atomically."""
    raw = _lookup([SCANNET_CLASSES[name][0] for name in scene.class_names])
    k, frames = shared_intrinsics_frames(scene)
    with atomic_dir(folder) as tmp:
        for sub in ("color", "depth", "pose", "intrinsic", "label-filt", "instance-filt"):
            (tmp / sub).mkdir()
        write_matrix_txt(tmp / "intrinsic" / "intrinsic_color.txt", _k4(k))  # colour stored at depth size
        write_matrix_txt(tmp / "intrinsic" / "intrinsic_depth.txt", _k4(k))
        for i, frame in enumerate(frames):
            write_jpeg(tmp / "color" / f"{i}.jpg", frame["rgb"], jpeg_quality)
            write_png(tmp / "depth" / f"{i}.png", _depth_mm(frame["depth"]))
            write_png(tmp / "label-filt" / f"{i}.png", raw[frame["semantic"]].astype(np.uint16))
            write_png(tmp / "instance-filt" / f"{i}.png", frame["objects"].astype(np.uint16))
            write_matrix_txt(tmp / "pose" / f"{i}.txt", scene.camera_poses[i])
    return Path(folder)


def panoptic_rgb(semantic: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """(H, W) top-100 index (-1 = none) and object id -> PanSt3R's id2rgb of instance * 256 + class."""
    ids = np.where(semantic >= 0, objects * PANOPTIC_CLS_SEP + semantic, 0).astype(np.int64)
    return np.stack([ids % 256, ids // 256 % 256, ids // 65536], axis=-1).astype(np.uint8)


def write_scannetpp_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as PanSt3R's preprocessed ScanNet++ DSLR scene (`scene_metadata.npz` ...), atomically."""
    names = load_class_set("scannetpp100").names
    index = _lookup([names.index(n) if (n := SCANNETPP_CLASSES[c]) else -1 for c in scene.class_names])
    index[-1] = -1  # unlabelled stays unlabelled
    semantic = index[scene.semantic]
    objects = np.where(semantic >= 0, object_ids(scene), 0)
    stems = [f"DSC{i:05d}" for i in range(len(scene.images))]
    colmap_k = scene.intrinsics.copy()
    colmap_k[:, :2, 2] += 0.5  # COLMAP's pixel-centre convention
    with atomic_dir(folder) as tmp:
        for sub in ("images", "depth", "panoptic"):
            (tmp / sub).mkdir()
        for i, stem in enumerate(stems):
            write_jpeg(tmp / "images" / f"{stem}.jpg", scene.images[i], jpeg_quality)
            write_png(tmp / "depth" / f"{stem}.png", _depth_mm(scene.depth[i]))
            write_png(tmp / "panoptic" / f"{stem}.png", panoptic_rgb(semantic[i], objects[i]))
        np.savez(
            tmp / "scene_metadata.npz", trajectories=scene.camera_poses.astype(np.float64),
            intrinsics=colmap_k, images=np.array(stems), pairs=np.zeros((0, 3)), cls_sep=PANOPTIC_CLS_SEP,
        )  # fmt: skip
    return Path(folder)


def scannet_label_tsv(class_names: list[str] | tuple[str, ...] = CLASS_NAMES) -> str:
    """The rows of `scannetv2-labels.combined.tsv` for the procedural classes (same columns as ScanNet's)."""
    rows = [TSV_HEADER]
    for name in class_names:
        raw_id, raw_name, nyu_id, nyu_name = SCANNET_CLASSES[name]
        rows.append(f"{raw_id}\t{raw_name}\t{raw_name}\t1\t{nyu_id}\t{nyu_name}\n")
    return "".join(rows)


def split_names(names: list[str], val_scenes: int) -> tuple[list[str], list[str]]:
    """(train, val): the last `val_scenes` scenes validate; a single scene is in both lists."""
    if len(names) == 1:
        return names, names
    val = max(1, min(val_scenes, len(names) - 1))
    return names[:-val], names[-val:]


def write_dataset_files(out: str | Path, layout: str, names: list[str], val_scenes: int) -> None:
    """The files next to the scenes that the readers / recipes need: split lists (and ScanNet's TSV)."""
    out = Path(out)
    train, val = split_names(sorted(names), val_scenes)
    if layout == "scannet":
        atomic_write_text(out / "scannetv2_train.txt", "\n".join(train) + "\n")
        atomic_write_text(out / "scannetv2_val.txt", "\n".join(val) + "\n")
        atomic_write_text(out / "scannetv2-labels.combined.tsv", scannet_label_tsv())
    elif layout == "scannetpp":
        (out / "splits").mkdir(exist_ok=True)
        atomic_write_text(out / "splits" / "nvs_sem_train.txt", "\n".join(train) + "\n")
        atomic_write_text(out / "splits" / "nvs_sem_val.txt", "\n".join(val) + "\n")


__all__ = ["LAYOUTS", "scene_name", "write_dataset_files", "write_scannet_scene", "write_scannetpp_scene"]
