"""Write a `SceneData` to a scene folder in the ScanNet-like layout of docs/data_format.md."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np

from pano3d.data.io import DEPTH_SCALE, write_jpeg, write_matrix_txt, write_ply, write_png
from pano3d.data.synth.generate import SceneData
from pano3d.utils.atomic import atomic_dir

SCENE_FORMAT = "pano3d-scene-1"
LABEL_OFFSET = 1  # label PNG / mesh value = class index + 1; 0 = unlabelled


def _intrinsic_4x4(k: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = k
    return out


def scene_meta(scene: SceneData, image_format: str, extra: dict | None = None) -> dict:
    frames, height, width = scene.depth.shape
    meta = {
        "format": SCENE_FORMAT,
        "generator_version": scene.generator_version,
        "class_set_version": scene.class_set_version,
        "name": scene.name,
        "seed": scene.seed,
        "num_frames": frames,
        "width": width,
        "height": height,
        "image_format": image_format,
        "depth_scale": DEPTH_SCALE,
        "label_offset": LABEL_OFFSET,
        "class_names": list(scene.class_names),
        "thing_classes": [bool(t) for t in scene.thing_classes],
        "instances": [
            {"id": int(i), "class_id": int(c), "class_name": scene.class_names[c]}
            for i, c in sorted(scene.instance_classes.items())
        ],
        "room_type": scene.geometry.room_type,
        "mesh": f"{scene.name}_vh_clean_2.labels.ply",
    }
    meta.update(extra or {})
    return meta


def write_scene(
    scene: SceneData,
    folder: str | Path,
    image_format: Literal["png", "jpg"] = "png",
    jpeg_quality: int = 95,
    mesh_max_edge: float | None = 0.1,
    extra_meta: dict | None = None,
) -> Path:
    """Write `scene` into `folder` atomically (readers see the old folder or the complete new one).

    mesh_max_edge: edge length of the dense labelled mesh (None = no mesh file).
    """
    folder = Path(folder)
    with atomic_dir(folder) as tmp:
        for sub in ("color", "depth", "pose", "intrinsic", "label", "instance"):
            (tmp / sub).mkdir()
        for i in range(len(scene.images)):
            if image_format == "jpg":
                write_jpeg(tmp / "color" / f"{i}.jpg", scene.images[i], jpeg_quality)
            else:
                write_png(tmp / "color" / f"{i}.png", scene.images[i])
            depth_mm = np.clip(np.round(scene.depth[i] * DEPTH_SCALE), 0, 65535).astype(np.uint16)
            write_png(tmp / "depth" / f"{i}.png", depth_mm)
            write_png(tmp / "label" / f"{i}.png", (scene.semantic[i] + LABEL_OFFSET).astype(np.uint16))
            write_png(tmp / "instance" / f"{i}.png", scene.instance[i].astype(np.uint16))
            write_matrix_txt(tmp / "pose" / f"{i}.txt", scene.camera_poses[i])
            write_matrix_txt(tmp / "intrinsic" / f"{i}.txt", _intrinsic_4x4(scene.intrinsics[i]))
        if np.allclose(scene.intrinsics, scene.intrinsics[:1]):  # ScanNet-style shared files when constant
            write_matrix_txt(tmp / "intrinsic" / "intrinsic_color.txt", _intrinsic_4x4(scene.intrinsics[0]))
            write_matrix_txt(tmp / "intrinsic" / "intrinsic_depth.txt", _intrinsic_4x4(scene.intrinsics[0]))
        meta = scene_meta(scene, image_format, extra_meta)
        if mesh_max_edge is not None:
            mesh = scene.dense_mesh(mesh_max_edge)
            fields = {
                "x": mesh.vertices[:, 0], "y": mesh.vertices[:, 1], "z": mesh.vertices[:, 2],
                "red": mesh.colors[:, 0], "green": mesh.colors[:, 1], "blue": mesh.colors[:, 2],
                "alpha": np.full(len(mesh.vertices), 255, dtype=np.uint8),
                "label": (mesh.semantic + LABEL_OFFSET).astype(np.uint16),
                "instance": mesh.instance.astype(np.uint16),
            }  # fmt: skip
            write_ply(tmp / meta["mesh"], fields, mesh.faces)
        else:
            meta["mesh"] = None
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return folder
