"""GPU timing of the official-size backbones: 100 frames at 512 px (paper: MUSt3R 2.4 s, Pi3 10.8 s on
one H100; our target for the MUSt3R-size model is <= 1.5 s). NOT RUN YET: no GPU was available.

Online (MUSt3R size, `official_512`, 512x384 landscape frames): encode all frames, one update with
`--keyframes` linspace keyframes, render every frame in chunks of `--chunk` (the predict pipeline).
All-to-all (Pi3 size, `official`): one forward over `--pi3-frames` frames at 518x378 (the 14 px
grid nearest 512x384). bf16 autocast (falls back to fp32 where unsupported, see
`pano3d.runtime.precision.resolve_precision`), SDPA restricted to the flash / efficient kernels
(`--sdpa math` to compare), optional `torch.compile` of the transformer blocks. Timings are CUDA
events around the whole sequence after `--warmup` runs, with `torch.cuda.synchronize()`; the
peak allocated memory is recorded. Random weights (the speed does not depend on them).

    python benchmarks/gpu_timing.py --models online all_to_all --frames 100 --dtype bf16 \
        [--compile] -o benchmarks/results/gpu_timing.json

`--device cpu --frames 2 --size 64 --presets tiny` is a smoke run without a GPU.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

import torch

PAPER_SECONDS = {"online": 2.4, "all_to_all": 10.8}
TARGET_SECONDS = {"online": 1.5}


def _sdpa_context(choice: str, device: torch.device):
    if device.type != "cuda" or choice == "default":
        return contextlib.nullcontext()
    from torch.nn.attention import SDPBackend, sdpa_kernel

    backends = {
        "flash": [SDPBackend.FLASH_ATTENTION, SDPBackend.EFFICIENT_ATTENTION],
        "math": [SDPBackend.MATH],
    }[choice]
    return sdpa_kernel(backends)


def build(kind: str, preset: str | None, device: torch.device, compile_blocks: bool):
    if kind == "online":
        from pano3d.backbones.online import OnlineBackbone, online_preset

        model = OnlineBackbone(online_preset(preset or "official_512"))
    else:
        from pano3d.backbones.all_to_all import AllToAllBackbone, all_to_all_preset

        model = AllToAllBackbone(all_to_all_preset(preset or "official"))
    model = model.eval().to(device)
    if compile_blocks:
        for module in model.modules():
            if isinstance(module, torch.nn.ModuleList):
                for i, block in enumerate(module):
                    module[i] = torch.compile(block, dynamic=True)
    return model


def run_online(model, images: torch.Tensor, keyframes: int, chunk: int):
    from pano3d.backbones.online import select_views

    n = images.shape[1]
    idx = sorted({int(round(i * (n - 1) / max(1, keyframes - 1))) for i in range(min(keyframes, n))})
    memory, _ = model.update(model.encode(images[:, idx]))
    for start in range(0, n, chunk):
        enc = model.encode(images[:, start : start + chunk])
        model.render(select_views(enc, slice(None)), memory)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["online", "all_to_all"])
    parser.add_argument("--presets", nargs="+", default=None, help="one per model (default: official)")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--pi3-frames", type=int, default=None, help="default: --frames")
    parser.add_argument("--size", type=int, default=512, help="long side (height = 3/4 of it)")
    parser.add_argument("--keyframes", type=int, default=20)
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--dtype", choices=["bf16", "fp32"], default="bf16")
    parser.add_argument("--sdpa", choices=["flash", "math", "default"], default="flash")
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("-o", "--output", default="benchmarks/results/gpu_timing.json")
    args = parser.parse_args()
    from pano3d.runtime.precision import resolve_precision
    from pano3d.utils.machine import machine_info

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("no CUDA device: this benchmark needs a GPU (use --device cpu for a smoke run)")
    precision = resolve_precision(args.dtype, device)
    rows = []
    for i, kind in enumerate(args.models):
        preset = args.presets[i] if args.presets else None
        model = build(kind, preset, device, args.compile)
        if kind == "online":
            height, width = args.size * 3 // 4 // 16 * 16, args.size
            frames = args.frames
        else:
            height, width = round(args.size * 0.75 / 14) * 14, round(args.size / 14) * 14
            frames = args.pi3_frames or args.frames
        images = torch.rand(1, frames, 3, height, width, device=device)
        times = []
        with torch.inference_mode(), precision.autocast(), _sdpa_context(args.sdpa, device):
            for r in range(args.warmup + args.repeats):
                if device.type == "cuda":
                    torch.cuda.synchronize()
                    torch.cuda.reset_peak_memory_stats()
                start = time.perf_counter()
                if kind == "online":
                    run_online(model, images, args.keyframes, args.chunk)
                else:
                    model(images)
                if device.type == "cuda":
                    torch.cuda.synchronize()
                if r >= args.warmup:
                    times.append(time.perf_counter() - start)
        row = {
            "model": kind,
            "preset": preset or ("official_512" if kind == "online" else "official"),
            "frames": frames,
            "height": height,
            "width": width,
            "precision": precision.name,
            "sdpa": args.sdpa,
            "compile": args.compile,
            "seconds": times,
            "min_seconds": min(times),
            "frames_per_s": frames / min(times),
            "paper_seconds_100_frames": PAPER_SECONDS.get(kind),
            "target_seconds_100_frames": TARGET_SECONDS.get(kind),
            "peak_allocated_gib": torch.cuda.max_memory_allocated() / 2**30
            if device.type == "cuda"
            else None,
        }
        rows.append(row)
        print(
            f"{kind:<11}{row['preset']:<14}{frames:>5} frames {width}x{height} {precision.name} "
            f"min {row['min_seconds']:.2f} s  ({row['frames_per_s']:.1f} frames/s)  "
            f"paper {row['paper_seconds_100_frames']} s"
        )
        del model, images
        if device.type == "cuda":
            torch.cuda.empty_cache()
    info = machine_info()
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": info, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
