"""Prepacked vs dense-weight oneDNN linears on the online backbone, interleaved in one process.

The predict pipeline on `--frames` frames (linspace keyframes, one update, render in chunks of 8)
per (dtype, prepack) side; the packed copies are dropped after every run, so each prepacked run
pays its reordering, as `Predictor.predict` does. Min and all wall times per side.

    python benchmarks/prepack_speed.py --preset official_224 --frames 26 --repeats 2 \
        -o benchmarks/results/prepack_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from pano3d.backbones.online import OnlineBackbone
from pano3d.backbones.online.config import online_preset
from pano3d.layers.onednn_linear import clear_prepacked, use_onednn_linears
from pano3d.utils.machine import machine_info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="official_224")
    parser.add_argument("--frames", type=int, default=26)
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("-o", "--output", default="benchmarks/results/prepack_speed.json")
    args = parser.parse_args()
    torch.manual_seed(0)
    model = OnlineBackbone(online_preset(args.preset)).eval()
    images = torch.rand(1, args.frames, 3, args.size, args.size)
    keyframes = sorted({int(i) for i in np.linspace(0, args.frames - 1, min(20, args.frames)).round()})

    def run() -> None:
        memory, _ = model.update(model.encode(images[:, keyframes]))
        for start in range(0, args.frames, args.chunk):
            model.render(model.encode(images[:, start : start + args.chunk]), memory)

    seconds: dict[str, list[float]] = {}
    with torch.inference_mode():
        for repeat in range(args.repeats):
            for dtype in args.dtypes:
                for prepack in (False, True):
                    use_onednn_linears(model, prepack=prepack)
                    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bf16"):
                        start = time.perf_counter()
                        run()
                        elapsed = time.perf_counter() - start
                    clear_prepacked(model)
                    side = f"{dtype} {'prepacked' if prepack else 'dense'}"
                    seconds.setdefault(side, []).append(elapsed)
                    print(f"{repeat}  {side:<15} {elapsed:7.2f} s  load {os.getloadavg()[0]:.2f}", flush=True)
    for side, times in seconds.items():
        print(f"{side:<15} min {min(times):7.2f} s")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {"machine": machine_info(), "args": vars(args), "seconds": seconds}
    record["load_average"] = os.getloadavg()
    out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
