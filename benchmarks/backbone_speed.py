"""Backbone forward speed and peak memory against the number of frames.

Each (backbone, preset, frames, dtype) cell runs in a fresh subprocess so that its peak RSS is its
own. Online backbone: encode all frames, one memory update with up to 20 linspace keyframes, then
render every frame in chunks of 8 (the predict pipeline). All-to-all: one forward over all frames.
Preset `official` means `official_224` for the online backbone. The linears run as `pano3d predict`
runs them on CPU (`pano3d.layers.onednn_linear`: oneDNN, weights prepacked under bf16);
`--linears plain` keeps plain `nn.Linear`. One warm-up pass over 2 frames
(first allocations) precedes the timed pass; the peak RSS includes it. Each row records wall and
CPU (process) time, the load average and the machine (CPU flags, torch version, threads); a cell
that fails (e.g. out of memory) or times out ends that (backbone, preset, dtype) sweep.

    python benchmarks/backbone_speed.py --backbones online all_to_all --presets small base \
        --frames 10 50 100 --size 224 --dtypes fp32 bf16 -o benchmarks/results/backbone_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch


def build(backbone: str, preset: str):
    if backbone == "online":
        from pano3d.backbones.online.config import online_preset
        from pano3d.backbones.online.model import OnlineBackbone

        return OnlineBackbone(online_preset("official_224" if preset == "official" else preset)).eval()
    from pano3d.backbones.all_to_all.config import all_to_all_preset
    from pano3d.backbones.all_to_all.model import AllToAllBackbone

    return AllToAllBackbone(all_to_all_preset(preset)).eval()


def _run(model, backbone: str, images: torch.Tensor, chunk: int) -> None:
    frames = images.shape[1]
    if backbone == "online":
        keyframes = sorted({int(i) for i in np.linspace(0, frames - 1, min(20, frames)).round()})
        memory, _ = model.update(model.encode(images[:, keyframes]))
        for s in range(0, frames, chunk):
            model.render(model.encode(images[:, s : s + chunk]), memory)
    else:
        model(images)


def run_cell(
    backbone: str, preset: str, frames: int, size: int, dtype: str, chunk: int, linears: str = "auto"
) -> dict:
    from pano3d.layers.onednn_linear import use_onednn_linears

    torch.manual_seed(0)
    model = build(backbone, preset)
    prepack = dtype == "bf16"  # as Predictor.predict
    onednn = use_onednn_linears(model, prepack=prepack) if linears == "auto" else 0
    if backbone == "all_to_all":
        size = size // 14 * 14
    images = torch.rand(1, frames, 3, size, size)
    ctx = (
        torch.autocast("cpu", dtype=torch.bfloat16)
        if dtype == "bf16"
        else torch.autocast("cpu", enabled=False)
    )
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with torch.inference_mode(), ctx:
        _run(model, backbone, images[:, :2], chunk)  # warm-up
        start, cpu = time.perf_counter(), time.process_time()
        _run(model, backbone, images, chunk)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "backbone": backbone,
        "preset": preset,
        "frames": frames,
        "size": size,
        "dtype": dtype,
        "seconds": seconds,
        "frames_per_s": frames / seconds,
        "cpu_s": cpu,
        "threads": torch.get_num_threads(),
        "load_average": os.getloadavg(),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_before_mb": rss_before / 1024,
        "params": sum(p.numel() for p in model.parameters()),
        "linears": ("onednn prepacked" if prepack else "onednn") if onednn else "plain",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbones", nargs="+", default=["online", "all_to_all"])
    parser.add_argument("--presets", nargs="+", default=["small", "base", "official"])
    parser.add_argument("--frames", nargs="+", type=int, default=[10, 50, 100, 200, 500, 1000])
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--timeout", type=float, default=900)
    parser.add_argument("--linears", choices=["auto", "plain"], default="auto")
    parser.add_argument("-o", "--output", default="benchmarks/results/backbone_speed.json")
    parser.add_argument("--cell", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cell:
        b, p, f, s, d = args.cell
        print(json.dumps(run_cell(b, p, int(f), int(s), d, args.chunk, args.linears)))
        return
    from pano3d.utils.machine import machine_info

    rows = []
    header = f"{'backbone':<11}{'preset':<14}{'frames':>7}{'dtype':>6}{'frames/s':>10}{'peak RSS MB':>13}"
    print(header)
    for b in args.backbones:
        for p in args.presets:
            for d in args.dtypes:
                for f in args.frames:
                    cmd = [sys.executable, __file__, "--cell", b, p, str(f), str(args.size), d]
                    cmd += ["--chunk", str(args.chunk), "--linears", args.linears]
                    try:
                        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
                    except subprocess.TimeoutExpired:
                        print(f"{b:<11}{p:<14}{f:>7}{d:>6}   timeout after {args.timeout:.0f} s")
                        break
                    if proc.returncode != 0:
                        reason = (proc.stderr.strip().splitlines() or ["?"])[-1][:60]
                        print(f"{b:<11}{p:<14}{f:>7}{d:>6}   failed: {reason}")
                        break
                    row = json.loads(proc.stdout.strip().splitlines()[-1])
                    rows.append(row)
                    print(
                        f"{b:<11}{p:<14}{f:>7}{d:>6}{row['frames_per_s']:>10.2f}{row['peak_rss_mb']:>13.0f}"
                    )
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine_info(), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
