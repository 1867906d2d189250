"""Post-processing (`build_prediction`) and export (`pano3d.save`) throughput in points/s.

Random model outputs of N frames at H x W with K queries and C classes (mask logits at 1/4 of the
frame size, as the head produces), then `build_prediction` (semantic + panoptic inference, tiled)
and `pano3d.save` (all default exports) into a temporary folder. Wall and CPU time, the load
average and the machine are recorded.

    python benchmarks/postprocess_speed.py --frames 10 50 --size 224 --queries 50 --classes 20 \
        -o benchmarks/results/postprocess_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def outputs_for(frames: int, size: int, queries: int, classes: int):
    from pano3d.inference.postprocess import ModelOutputs

    g = torch.Generator().manual_seed(0)
    poses = torch.eye(4).repeat(frames, 1, 1)
    intrinsics = torch.tensor([[size, 0, size / 2], [0, size, size / 2], [0, 0, 1.0]]).repeat(frames, 1, 1)
    return ModelOutputs(
        points=torch.randn(frames, size, size, 3, generator=g),
        conf=1 + torch.rand(frames, size, size, generator=g) * 10,
        camera_poses=poses,
        intrinsics=intrinsics,
        class_logits=torch.randn(queries, classes + 1, generator=g) * 3,
        mask_logits=(torch.randn(queries, frames, size // 4, size // 4, generator=g) * 4).half(),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", nargs="+", type=int, default=[10, 50])
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--classes", type=int, default=20)
    parser.add_argument("-o", "--output", default="benchmarks/results/postprocess_speed.json")
    args = parser.parse_args()
    from pano3d.export.writer import write_outputs
    from pano3d.inference.postprocess import build_prediction
    from pano3d.utils.machine import machine_info

    rows = []
    names = [f"class_{i}" for i in range(args.classes)]
    is_thing = np.arange(args.classes) % 2 == 0
    print(
        f"{'frames':>6}{'points':>11}{'post s':>8}{'post Mpt/s':>11}{'save s':>8}{'save Mpt/s':>11}{'ld':>4}"
    )
    for frames in args.frames:
        outputs = outputs_for(frames, args.size, args.queries, args.classes)
        images = np.random.default_rng(0).integers(0, 256, (frames, args.size, args.size, 3), dtype=np.uint8)
        wall, cpu = time.perf_counter(), time.process_time()
        prediction = build_prediction(outputs, images, [f"{i:06d}" for i in range(frames)], names, is_thing)
        post_wall, post_cpu = time.perf_counter() - wall, time.process_time() - cpu
        with tempfile.TemporaryDirectory() as tmp:
            wall, cpu = time.perf_counter(), time.process_time()
            write_outputs(prediction, Path(tmp) / "out")
            save_wall, save_cpu = time.perf_counter() - wall, time.process_time() - cpu
        points = frames * args.size * args.size
        row = {
            "frames": frames,
            "size": args.size,
            "queries": args.queries,
            "classes": args.classes,
            "points": points,
            "postprocess_s": post_wall,
            "postprocess_cpu_s": post_cpu,
            "postprocess_points_per_s": points / post_wall,
            "save_s": save_wall,
            "save_cpu_s": save_cpu,
            "save_points_per_s": points / save_wall,
            "load_average": os.getloadavg(),
        }
        rows.append(row)
        print(
            f"{frames:>7}{points:>11}{post_wall:>8.2f}{points / post_wall / 1e6:>11.2f}"
            f"{save_wall:>8.2f}{points / save_wall / 1e6:>11.2f}{os.getloadavg()[0]:>6.2f}"
        )
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"machine": machine_info(), "threads": torch.get_num_threads(), "rows": rows}, indent=2)
    )


if __name__ == "__main__":
    main()
