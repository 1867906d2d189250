"""Generate many scenes into `OUT/scene_XXXX/`, in parallel worker processes."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from pano3d.data.synth.generate import generate_scene, scene_seed
from pano3d.data.synth.writer import write_scene
from pano3d.errors import UserError


@dataclass
class SynthJob:
    out: str
    seed: int
    frames: int = 24
    size: tuple[int, int] = (224, 224)
    image_format: str = "png"
    mesh: bool = True


def scene_name(index: int) -> str:
    return f"scene_{index:04d}"


def _generate_one(job: SynthJob, index: int) -> str:
    name = scene_name(index)
    scene = generate_scene(scene_seed(job.seed, index), job.frames, job.size, name=name)
    write_scene(
        scene,
        Path(job.out) / name,
        image_format=job.image_format,  # type: ignore[arg-type]
        mesh_max_edge=0.1 if job.mesh else None,
        extra_meta={"dataset_seed": job.seed, "index": index},
    )
    return name


def _check_output(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise UserError(f"output {out} exists and is a file; give a folder path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out}: {exc.strerror}; choose another OUT") from None
    if not os.access(out, os.W_OK):
        raise UserError(f"output folder {out} is not writable; choose another OUT")


def generate_dataset(job: SynthJob, scenes: int, workers: int = 1, progress: bool = True) -> list[str]:
    """Write scenes 0..scenes-1; scene i uses seed `scene_seed(job.seed, i)`, so output does not depend
    on `workers`. Returns the scene folder names."""
    if scenes < 1:
        raise UserError(f"--scenes must be >= 1, got {scenes}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    out = Path(job.out)
    _check_output(out)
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
    return sorted(names)
