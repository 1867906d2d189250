"""Write scenes in the ScanNet-like layout of docs/data_format.md: one `SceneData` (`write_scene`) or a
whole dataset `OUT/scene_XXXX/` generated in parallel worker processes (`generate_dataset`), also in
the official ScanNet / ScanNet++ layouts of `layouts.py` (`layout=`)."""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from pano3d.data.io import DEPTH_SCALE, write_jpeg, write_matrix_txt, write_ply, write_png
from pano3d.data.synth import layouts, layouts_scannetpp
from pano3d.data.synth.generate import GENERATOR_VERSION, MAX_TURN_DEG, SceneData, generate_scene, scene_seed
from pano3d.errors import UserError
from pano3d.utils.atomic import atomic_dir, check_writable_dir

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
            write_png(tmp / "depth" / f"{i}.png", layouts.depth_mm(scene.depth[i]))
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


@dataclass(frozen=True)
class _SceneJob:
    out: str
    seed: int
    frames: int
    size: tuple[int, int]
    image_format: str
    mesh: bool
    threads: int | None = None  # render threads per scene (1 when worker processes run in parallel)
    layout: str = "pano3d"
    version: str = GENERATOR_VERSION


def scene_name(index: int) -> str:
    return layouts.scene_name("pano3d", index)


def _generate_one(job: _SceneJob, index: int) -> str:
    name = layouts.scene_name(job.layout, index)
    scene = generate_scene(
        scene_seed(job.seed, index), job.frames, job.size, name=name, threads=job.threads, version=job.version
    )
    if job.layout != "pano3d":
        write_layout_scene(job.layout, scene, Path(job.out) / name)
        return name
    write_scene(
        scene,
        Path(job.out) / name,
        image_format=job.image_format,  # type: ignore[arg-type]
        mesh_max_edge=0.1 if job.mesh else None,
        extra_meta={"dataset_seed": job.seed, "index": index},
    )
    return name


def write_layout_scene(layout: str, scene: SceneData, folder: str | Path) -> Path:
    """`scene` in the official layout `layout` (a key of `layouts.LAYOUTS` other than pano3d)."""
    writers = {
        "scannet": layouts.write_scannet_scene, "scannet-25k": layouts.write_scannet_25k_scene,
        "scannetpp": layouts_scannetpp.write_panst3r_scene,
        "scannetpp-toolkit": layouts_scannetpp.write_toolkit_scene,
        "scannetpp-nerfstudio": layouts_scannetpp.write_nerfstudio_scene,
    }  # fmt: skip
    return writers[layout](scene, folder)


def _check_output(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise UserError(f"output {out} exists and is a file; give a folder path")
    check_writable_dir(out, "choose another OUT")


def generate_dataset(
    out: str | Path,
    scenes: int,
    frames: int = 24,
    size: tuple[int, int] = (224, 224),
    seed: int = 0,
    workers: int = 1,
    image_format: Literal["png", "jpg"] = "png",
    mesh: bool = True,
    progress: bool = True,
    layout: str = "pano3d",
    val_scenes: int = 1,
    version: str = GENERATOR_VERSION,
) -> list[str]:
    """Write `out/scene_0000 .. scene_{scenes-1}`; scene i uses seed `scene_seed(seed, i)`, so the bytes
    do not depend on `workers`. size is (width, height). Returns the scene folder names.

    layout: another key of `layouts.LAYOUTS` writes that official ScanNet / ScanNet++ layout instead
    (JPEG colour, no mesh) with its split files, the last `val_scenes` scenes in the validation split.
    version: the scene generator (`generate.MAX_TURN_DEG`; default the newest, recorded in meta.json)."""
    if scenes < 1:
        raise UserError(f"--scenes must be >= 1, got {scenes}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if frames < 1:
        raise UserError(f"--frames must be >= 1, got {frames}")
    if layout not in layouts.LAYOUTS:
        raise UserError(f"--layout {layout!r}: allowed layouts are {', '.join(layouts.LAYOUTS)}")
    if val_scenes < 1:
        raise UserError(f"--val-scenes must be >= 1, got {val_scenes}")
    if version not in MAX_TURN_DEG:
        raise UserError(f"--generator-version {version!r}: known versions are {', '.join(MAX_TURN_DEG)}")
    out = Path(out)
    _check_output(out)
    job = _SceneJob(
        str(out), int(seed), int(frames), (int(size[0]), int(size[1])), image_format, bool(mesh),
        threads=None if workers == 1 else 1, layout=layout, version=version,
    )
    bar = tqdm(total=scenes, desc="scenes", unit="scene", disable=not progress)
    names = []
    try:
        if workers == 1:
            for index in range(scenes):
                names.append(_generate_one(job, index))
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")  # no forked thread state (BLAS, embree)
            with ProcessPoolExecutor(max_workers=min(workers, scenes), mp_context=context) as pool:
                futures = [pool.submit(_generate_one, job, index) for index in range(scenes)]
                for future in as_completed(futures):
                    names.append(future.result())
                    bar.update()
    finally:
        bar.close()
    layouts.write_dataset_files(out, layout, names, val_scenes)
    return sorted(names)
