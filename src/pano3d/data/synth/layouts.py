"""Procedural scenes written in the official layouts that `pano3d.data.real` reads (`pano3d synth --layout`),
so every recipe has a dataset it can run on without a download. ScanNet here, ScanNet++ in
`layouts_scannetpp.py`; `LAYOUTS` maps each `--layout` to the reader's dataset and layout.

* `scannet` (reader layout `sensreader`): ScanNet's SensReader export with the 2D label images, one scene
  `OUT/sceneXXXX_00/` (`color/<i>.jpg`, `depth/<i>.png` uint16 mm, `pose/<i>.txt`,
  `intrinsic/intrinsic_{color,depth}.txt`, `label-filt/<i>.png` raw ScanNet category ids,
  `instance-filt/<i>.png` object ids); at `OUT/` the split files `scannetv2_train.txt` /
  `scannetv2_val.txt` and `scannetv2-labels.combined.tsv` (the rows of the procedural classes).
* `scannet-25k` (`frames_25k`): the benchmark's `scannet_frames_25k` subset (6-digit names, K at the
  scene root, NYU40 labels, frame-local instance ids), same files at `OUT/`.

ScanNet shares one K per scene: frames of a scene that zooms are re-imaged at its longest focal
length (a centred magnification, so no pixel is invented). The procedural classes map to ScanNet's by
name (`SCANNET_CLASSES`). Stuff pixels get an object id too (one per stuff class and scene), as in the
real annotations, where every segment belongs to an object; the readers keep ids of thing classes only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pano3d.data.io import DEPTH_SCALE, write_jpeg, write_matrix_txt, write_png
from pano3d.data.synth.classes import CLASS_NAMES
from pano3d.data.synth.generate import SceneData
from pano3d.utils.atomic import atomic_dir, atomic_write_text

# `pano3d synth --layout` value -> (dataset, reader layout) of `pano3d.data.real`
LAYOUTS = {
    "pano3d": ("synth", "pano3d"), "scannet": ("scannet", "sensreader"),
    "scannet-25k": ("scannet", "frames_25k"),
    "scannetpp": ("scannetpp", "panst3r"), "scannetpp-toolkit": ("scannetpp", "toolkit"),
    "scannetpp-nerfstudio": ("scannetpp", "nerfstudio"),
}  # fmt: skip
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
TSV_HEADER = "id\traw_category\tcategory\tcount\tnyu40id\tnyu40class\n"


def scene_name(layout: str, index: int) -> str:
    """Folder name of scene `index`: ScanNet's `sceneXXXX_00`, ScanNet++'s 10 hex digits."""
    dataset = LAYOUTS[layout][0]
    if dataset == "scannet":
        return f"scene{index:04d}_00"
    if dataset == "scannetpp":
        return f"{index:010x}"
    return f"scene_{index:04d}"


def object_ids(scene: SceneData) -> np.ndarray:
    """(F, H, W) object id of every labelled pixel: the thing's instance id, or one id per stuff class
    (above every thing id); 0 where unlabelled."""
    first_stuff = max(scene.instance_classes, default=0) + 1
    stuff = np.where(scene.semantic >= 0, first_stuff + scene.semantic, 0)
    return np.where(scene.instance > 0, scene.instance, stuff).astype(np.int64)


def class_lookup(values: list[int]) -> np.ndarray:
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


def depth_mm(depth: np.ndarray) -> np.ndarray:
    """z-depth in metres -> uint16 millimetres as the depth PNGs store it (0 = invalid)."""
    return np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def _k4(k: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = k
    return out


def write_scannet_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as a ScanNet SensReader export with `label-filt/` / `instance-filt/`, atomically."""
    raw = class_lookup([SCANNET_CLASSES[name][0] for name in scene.class_names])
    k, frames = shared_intrinsics_frames(scene)
    with atomic_dir(folder) as tmp:
        for sub in ("color", "depth", "pose", "intrinsic", "label-filt", "instance-filt"):
            (tmp / sub).mkdir()
        write_matrix_txt(tmp / "intrinsic" / "intrinsic_color.txt", _k4(k))  # colour stored at depth size
        write_matrix_txt(tmp / "intrinsic" / "intrinsic_depth.txt", _k4(k))
        for i, frame in enumerate(frames):
            write_jpeg(tmp / "color" / f"{i}.jpg", frame["rgb"], jpeg_quality)
            write_png(tmp / "depth" / f"{i}.png", depth_mm(frame["depth"]))
            write_png(tmp / "label-filt" / f"{i}.png", raw[frame["semantic"]].astype(np.uint16))
            write_png(tmp / "instance-filt" / f"{i}.png", frame["objects"].astype(np.uint16))
            write_matrix_txt(tmp / "pose" / f"{i}.txt", scene.camera_poses[i])
    return Path(folder)


def write_scannet_25k_scene(scene: SceneData, folder: str | Path, jpeg_quality: int = 95) -> Path:
    """`scene` as a scene of `scannet_frames_25k` (frames named 100·i with 6 digits, K at the scene root,
    uint8 NYU40 labels, uint16 instances NYU40 · 1000 + k with k counting that label's objects in the
    frame, in the order of their object ids, as BenchmarkScripts/2d_helpers writes them), atomically."""
    nyu40 = class_lookup([SCANNET_CLASSES[name][2] for name in scene.class_names])
    k, frames = shared_intrinsics_frames(scene)
    with atomic_dir(folder) as tmp:
        for sub in ("color", "depth", "pose", "label", "instance"):
            (tmp / sub).mkdir()
        write_matrix_txt(tmp / "intrinsics_color.txt", _k4(k))
        write_matrix_txt(tmp / "intrinsics_depth.txt", _k4(k))
        for i, frame in enumerate(frames):
            stem = f"{100 * i:06d}"
            label = nyu40[frame["semantic"]]
            instance = np.zeros(label.shape, np.uint16)
            for value in np.unique(label[label > 0]):
                ids = np.unique(frame["objects"][(label == value) & (frame["objects"] > 0)])
                for count, object_id in enumerate(ids, start=1):
                    instance[(label == value) & (frame["objects"] == object_id)] = value * 1000 + count
            write_jpeg(tmp / "color" / f"{stem}.jpg", frame["rgb"], jpeg_quality)
            write_png(tmp / "depth" / f"{stem}.png", depth_mm(frame["depth"]))
            write_png(tmp / "label" / f"{stem}.png", label.astype(np.uint8))
            write_png(tmp / "instance" / f"{stem}.png", instance)
            write_matrix_txt(tmp / "pose" / f"{stem}.txt", scene.camera_poses[i])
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
    if LAYOUTS[layout][0] == "scannet":
        atomic_write_text(out / "scannetv2_train.txt", "\n".join(train) + "\n")
        atomic_write_text(out / "scannetv2_val.txt", "\n".join(val) + "\n")
        atomic_write_text(out / "scannetv2-labels.combined.tsv", scannet_label_tsv())
    elif LAYOUTS[layout][0] == "scannetpp":
        (out / "splits").mkdir(exist_ok=True)
        atomic_write_text(out / "splits" / "nvs_sem_train.txt", "\n".join(train) + "\n")
        atomic_write_text(out / "splits" / "nvs_sem_val.txt", "\n".join(val) + "\n")
