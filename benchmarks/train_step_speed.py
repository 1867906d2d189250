"""Training steps/s of the Pano3D task in fp32 and bf16 autocast (CPU), on in-memory scenes.

    python benchmarks/train_step_speed.py --model small --stage geometry joint --size 224 \
        --frames 8 --batch 2 --steps 3 -o benchmarks/results/train_step_speed.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

import torch

from pano3d.data.sample import collate, sample_from_scene
from pano3d.data.synth.generate import generate_scene
from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig
from pano3d.utils.machine import machine_info


def batch_of(size: int, frames: int, batch: int) -> dict:
    samples = [
        sample_from_scene(generate_scene(100 + i, frames=frames, size=(size, size))) for i in range(batch)
    ]
    return collate(samples)


def time_steps(task: Pano3DTask, batch: dict, steps: int, dtype: str) -> float:
    torch.manual_seed(0)
    model = task.build_model().train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=1e-4)
    ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if dtype == "bf16" else contextlib.nullcontext
    times = []
    for step in range(steps + 1):
        start = time.perf_counter()
        with ctx():
            out = task.training_step(model, batch, step)
        out.loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        times.append(time.perf_counter() - start)
    return sum(times[1:]) / steps  # the first step pays for allocations and caches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="small")
    parser.add_argument("--stage", nargs="+", default=["geometry", "joint"])
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--text-encoder", default="minilm")
    parser.add_argument("-o", "--output", default="benchmarks/results/train_step_speed.json")
    args = parser.parse_args()
    batch = batch_of(args.size, args.frames, args.batch)
    rows = []
    print(
        f"{'stage':<10}{'dtype':<6}{'s/step':>8}{'steps/s':>9}   ({args.model}, "
        f"{args.batch}x{args.frames} frames at {args.size}px, {torch.get_num_threads()} threads)"
    )
    for stage in args.stage:
        task = Pano3DTask(Pano3DTaskConfig(stage=stage, model=args.model, text_encoder=args.text_encoder))
        for dtype in args.dtypes:
            seconds = time_steps(task, batch, args.steps, dtype)
            rows.append({"stage": stage, "dtype": dtype, "seconds_per_step": seconds})
            print(f"{stage:<10}{dtype:<6}{seconds:>8.2f}{1 / seconds:>9.3f}")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine_info(), "args": vars(args), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
