"""Speed of the procedural scene generator (`pano3d synth`): frames per second at 224x224.

Measures, for scenes of 24 frames: layout + camera path, rendering (RGB + depth + semantic +
instance, one primary ray per pixel + shadow rays of the main light), and writing to disk; once in
this process and once with N worker processes generating scenes in parallel (like `--workers N`).
Wall time and CPU time are both reported: on a shared machine the wall time is inflated by the
other processes (see the load average in the JSON).

    .venv/bin/python benchmarks/synth_speed.py --scenes 4 --workers 2 --json out/bench/synth_speed.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np


def machine_info() -> dict:
    cpu_model, flags = platform.processor(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not cpu_model.strip():
                cpu_model = line.split(":", 1)[1].strip()
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    import torch

    try:
        import embreex

        embree_version = getattr(embreex, "__version__", "installed")
    except ImportError:
        embree_version = None
    return {
        "cpu_model": cpu_model,
        "cpu_flags": sorted(f for f in flags if f.startswith(("avx", "amx", "sse4", "fma"))),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "embreex": embree_version,
        "platform": platform.platform(),
    }


def time_one_scene(seed: int, frames: int, size: tuple[int, int], write: bool) -> dict:
    """Wall and CPU seconds of each stage of one scene."""
    from pano3d.data.synth.generate import generate_scene
    from pano3d.data.synth.render import Renderer
    from pano3d.data.synth.writer import write_scene

    stages = {}

    def clock():
        return time.perf_counter(), time.process_time()

    def record(name, start):
        wall, cpu = clock()
        stages[name] = {"wall_s": wall - start[0], "cpu_s": cpu - start[1]}
        return clock()

    t = clock()
    scene = generate_scene(seed, frames, size)
    t = record("generate_scene", t)
    renderer = Renderer(scene.geometry)
    # the rendering part alone, same cameras: on threads (the default) and on one thread, in an
    # order that alternates between scenes so a background load hits both alike
    sides = [("render_only", None), ("render_only_1_thread", 1)]
    for name, threads in sides if seed % 2 == 0 else sides[::-1]:
        renderer.render_many(scene.camera_poses, scene.intrinsics, *size, threads=threads)
        t = record(name, t)
    if write:
        with tempfile.TemporaryDirectory() as tmp:
            write_scene(scene, Path(tmp) / "scene", mesh_max_edge=None)
            t = record("write_frames_png", t)
            scene.dense_mesh(0.1)
            record("dense_mesh", t)
    return stages


def _generate_only(args) -> float:
    from pano3d.data.synth.generate import generate_scene

    start = time.process_time()
    generate_scene(*args)
    return time.process_time() - start


def summarise(results: list[dict], frames: int) -> dict:
    out = {}
    for stage in results[0]:
        wall = sum(r[stage]["wall_s"] for r in results)
        cpu = sum(r[stage]["cpu_s"] for r in results)
        n = frames * len(results)
        out[stage] = {"wall_s": wall, "cpu_s": cpu, "per_frame_wall_ms": 1000 * wall / n,
                      "per_frame_cpu_ms": 1000 * cpu / n}  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", default="224x224")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default="out/bench/synth_speed.json")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    size = (width, height)
    info = machine_info()

    time_one_scene(1000, 2, size, write=False)  # warm-up: imports, noise table
    serial_start = time.perf_counter()
    serial = [time_one_scene(seed, args.frames, size, write=True) for seed in range(args.scenes)]
    serial_wall = time.perf_counter() - serial_start

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        list(pool.map(_generate_only, [(1000 + i, 2, size) for i in range(args.workers)]))  # warm-up
        parallel_start = time.perf_counter()
        parallel_cpu = list(
            pool.map(_generate_only, [(seed, args.frames, size) for seed in range(args.scenes)])
        )
        parallel_wall = time.perf_counter() - parallel_start

    total_frames = args.frames * args.scenes
    serial_stages = summarise(serial, args.frames)
    render_only = serial_stages["render_only"]
    one_thread = serial_stages["render_only_1_thread"]
    result = {
        "machine": info,
        "config": {"scenes": args.scenes, "frames": args.frames, "size": size, "workers": args.workers},
        "serial": {
            "stages": serial_stages,
            "frames_per_s_render_wall": 1000 / render_only["per_frame_wall_ms"],
            "frames_per_s_render_cpu": 1000 / render_only["per_frame_cpu_ms"],
            "frames_per_s_render_1_thread_wall": 1000 / one_thread["per_frame_wall_ms"],
            "frames_per_s_generate_wall": 1000 / serial_stages["generate_scene"]["per_frame_wall_ms"],
            "frames_per_s_generate_cpu": 1000 / serial_stages["generate_scene"]["per_frame_cpu_ms"],
            "wall_s_all_stages": serial_wall,
        },
        "parallel": {
            "cpu_s_per_scene": parallel_cpu,
            "frames_per_s_wall": total_frames / parallel_wall,
            "wall_s": parallel_wall,
        },
        "load_average_after": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }

    print(f"pano3d synth speed, {width}x{height}, {args.frames} frames/scene, {args.scenes} scenes")
    print(f"CPU: {info['cpu_model']} ({info['logical_cpus']} logical), flags: {' '.join(info['cpu_flags'])}")
    print(f"load average before: {info['load_average_1_5_15']}, after: {result['load_average_after']}")
    print(f"{'stage (1 process)':<22}{'wall ms/frame':>15}{'cpu ms/frame':>15}")
    for stage, values in serial_stages.items():
        print(f"{stage:<22}{values['per_frame_wall_ms']:>15.1f}{values['per_frame_cpu_ms']:>15.1f}")
    one = result["serial"]["frames_per_s_render_1_thread_wall"]
    print(f"{'render frames/s, 1 thread (wall)':<22}{one:>15.1f}")
    print(f"{'render frames/s':<22}{result['serial']['frames_per_s_render_wall']:>15.1f}"
          f"{result['serial']['frames_per_s_render_cpu']:>15.1f}")  # fmt: skip
    generate = result["serial"]
    print(f"{'generate_scene frames/s':<22}{generate['frames_per_s_generate_wall']:>15.1f}"
          f"{generate['frames_per_s_generate_cpu']:>15.1f}")  # fmt: skip
    print(f"generate_scene frames/s with {args.workers} worker processes (wall): "
          f"{result['parallel']['frames_per_s_wall']:.1f}")  # fmt: skip
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
