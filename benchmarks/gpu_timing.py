"""GPU timing of the official-size backbones: the paper's Table A3 (100 frames at 512 px: MUSt3R
2.4 s, Pi3 10.8 s on one H100; our target for the MUSt3R-size model is <= 1.5 s), and the official
MUSt3R / Pi3 code on the same GPU when their checkouts are given. Not yet run on a GPU: no GPU has
been lent to this project (benchmarks/README.md says how the run is made).

Online (MUSt3R size, `official_512`, 512x384 landscape frames): encode the `--keyframes` linspace
keyframes, one update with them, then encode + render every frame in chunks of `--chunk` (the
predict pipeline). All-to-all (Pi3 size, `official`): one forward over `--pi3-frames` frames at
518x378 (the 14 px grid nearest 512x384). The official code runs the same sequence (its encoder and
decoder calls; `Pi3()(images)`) under the same autocast. bf16 autocast (falls back to fp32 where
unsupported, `pano3d.runtime.precision.resolve_precision`), SDPA restricted to the flash /
efficient kernels (`--sdpa math` to compare), optional `torch.compile` of the transformer blocks.
Timings: `torch.cuda.synchronize()` around the whole sequence after `--warmup` runs; the peak
allocated memory is recorded. Random weights (the speed does not depend on them); models are built
directly on the device.

    python benchmarks/gpu_timing.py --models online all_to_all --frames 100 --dtype bf16 \
        [--official-root /tmp/official --extra-path /tmp/offdeps] [--compile] -o gpu_timing.json

`--device cpu --frames 2 --size 64 --presets tiny tiny` is a smoke run without a GPU; the same
functions are stage `timing` of benchmarks/gpu_check.py.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from argparse import Namespace
from collections.abc import Callable
from pathlib import Path

import torch

PAPER_SECONDS = {"online": 2.4, "all_to_all": 10.8}
TARGET_SECONDS = {"online": 1.5}
DEFAULT_PRESETS = {"online": "official_512", "all_to_all": "official"}


def _sdpa_context(choice: str, device: torch.device):
    if device.type != "cuda" or choice == "default":
        return contextlib.nullcontext()
    from torch.nn.attention import SDPBackend, sdpa_kernel

    backends = {
        "flash": [SDPBackend.FLASH_ATTENTION, SDPBackend.EFFICIENT_ATTENTION],
        "math": [SDPBackend.MATH],
    }[choice]
    return sdpa_kernel(backends)


def frame_shape(kind: str, size: int) -> tuple[int, int]:
    """(height, width) of a frame whose long side is `size`: 4:3 on the backbone's patch grid."""
    if kind == "online":
        return size * 3 // 4 // 16 * 16, size
    return round(size * 0.75 / 14) * 14, round(size / 14) * 14


def build(kind: str, preset: str | None, device: torch.device, compile_blocks: bool):
    """Our backbone, built on `device` (no CPU initialisation of a 1B-parameter model)."""
    with torch.device(device):
        if kind == "online":
            from pano3d.backbones.online import OnlineBackbone, online_preset

            model = OnlineBackbone(online_preset(preset or DEFAULT_PRESETS[kind]))
        else:
            from pano3d.backbones.all_to_all import AllToAllBackbone, all_to_all_preset

            model = AllToAllBackbone(all_to_all_preset(preset or DEFAULT_PRESETS[kind]))
    model = model.eval().to(device)
    if compile_blocks:
        for module in model.modules():
            if isinstance(module, torch.nn.ModuleList):
                for i, block in enumerate(module):
                    module[i] = torch.compile(block, dynamic=True)
    return model


def keyframe_indices(frames: int, keyframes: int) -> list[int]:
    return sorted(
        {int(round(i * (frames - 1) / max(1, keyframes - 1))) for i in range(min(keyframes, frames))}
    )


def run_online(model, images: torch.Tensor, keyframes: int, chunk: int):
    from pano3d.backbones.online import select_views

    idx = keyframe_indices(images.shape[1], keyframes)
    memory, _ = model.update(model.encode(images[:, idx]))
    for start in range(0, images.shape[1], chunk):
        enc = model.encode(images[:, start : start + chunk])
        model.render(select_views(enc, slice(None)), memory)


# ------------------------------------------------------------------------- the official code
def official_online(size: int, device: torch.device, keyframes: int, chunk: int) -> Callable:
    """The official MUSt3R (ViT-L encoder, ViT-B decoder at `size`), same sequence as `run_online`."""
    from must3r.model import Dust3rEncoder, MUSt3R  # noqa: F401  (the eval'd strings use them)
    from official_compare import DEC_STR, ENC_STR

    with torch.device(device):
        enc = eval(ENC_STR.replace("(224, 224)", f"({size}, {size})")).eval()  # noqa: S307
        dec = eval(DEC_STR.replace("(224, 224)", f"({size}, {size})")).eval()  # noqa: S307

    def run(images: torch.Tensor) -> None:  # images (1, N, 3, H, W) in [0, 1]
        x = images[0] * 2 - 1
        shape = torch.tensor([list(x.shape[-2:])] * len(x), device=x.device)
        idx = keyframe_indices(len(x), keyframes)
        tokens, pos = enc(x[idx], shape[idx])
        memory, _ = dec(tokens[None], pos[None], shape[idx][None], None, render=False)
        for start in range(0, len(x), chunk):
            part = slice(start, start + chunk)
            tokens, pos = enc(x[part], shape[part])
            dec(tokens[None], pos[None], shape[part][None], memory, render=True)

    return run


def official_all_to_all(device: torch.device) -> Callable:
    from pi3.models.pi3 import Pi3

    with torch.device(device):
        model = Pi3().eval()
    return lambda images: model(images)


def add_official_paths(root: str, extra: list[str]) -> list[str]:
    """Put the official checkouts on sys.path; the names of those missing."""
    from official_compare import _add_paths

    _add_paths(Path(root), extra)
    missing = [name for name in ("must3r", "Pi3") if not (Path(root) / name).is_dir()]
    return missing


# ------------------------------------------------------------------------------------ timing
def time_sequence(
    call: Callable[[], None], device: torch.device, warmup: int, repeats: int, deadline: float | None = None
) -> tuple[list[float], float | None]:
    """Seconds of `repeats` calls after `warmup` ones (fewer when `deadline` comes near) and the
    peak allocated GiB (CUDA)."""
    times: list[float] = []
    cuda = device.type == "cuda"
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
    for r in range(warmup + repeats):
        if cuda:
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        call()
        if cuda:
            torch.cuda.synchronize(device)
        elapsed = time.perf_counter() - start
        if r >= warmup:
            times.append(elapsed)
        if deadline is not None and time.time() + elapsed * 1.3 > deadline and times:
            break
    peak = torch.cuda.max_memory_allocated(device) / 2**30 if cuda else None
    return times, peak


def time_models(args: Namespace, deadline: float | None = None, on_row: Callable | None = None) -> list[dict]:
    """One row per model of `args.models` (ours, then the official code when `official_root`)."""
    from pano3d.runtime.precision import resolve_precision

    device = torch.device(args.device)
    precision = resolve_precision(args.dtype, device)
    official_missing = add_official_paths(args.official_root, args.extra_path) if args.official_root else None
    rows = []
    for i, kind in enumerate(args.models):
        preset = args.presets[i] if args.presets else DEFAULT_PRESETS[kind]
        height, width = frame_shape(kind, args.size)
        frames = args.frames if kind == "online" else (args.pi3_frames or args.frames)
        images = torch.rand(1, frames, 3, height, width, device=device)
        row = {
            "model": kind,
            "preset": preset,
            "frames": frames,
            "height": height,
            "width": width,
            "precision": precision.name,
            "sdpa": args.sdpa,
            "compile": args.compile,
            "paper_seconds_100_frames": PAPER_SECONDS.get(kind),
            "target_seconds_100_frames": TARGET_SECONDS.get(kind),
        }
        sides = {"ours": lambda kind=kind, preset=preset: _ours(kind, preset, device, args)}
        if args.official_root:
            sides["official"] = lambda kind=kind: _official(kind, args, device, official_missing)
        for side, make in sides.items():
            if deadline is not None and time.time() > deadline:
                row[side] = {"skipped": "time budget"}
                continue
            try:
                call = make()
                with torch.inference_mode(), precision.autocast(), _sdpa_context(args.sdpa, device):
                    times, peak = time_sequence(
                        lambda call=call, images=images: call(images),
                        device,
                        args.warmup,
                        args.repeats,
                        deadline,
                    )
                row[side] = {
                    "seconds": times,
                    "min_seconds": min(times),
                    "frames_per_s": frames / min(times),
                    "peak_allocated_gib": peak,
                }
            except Exception as exc:  # e.g. the official code missing or out of memory: the row says so
                row[side] = {"error": f"{type(exc).__name__}: {str(exc)[:500]}"}
            call = None  # frees the model before the next side is built
            if device.type == "cuda":
                torch.cuda.empty_cache()
        if "min_seconds" in row["ours"] and "min_seconds" in row.get("official", {}):
            row["official_over_ours"] = row["official"]["min_seconds"] / row["ours"]["min_seconds"]
        rows.append(row)
        if on_row:
            on_row(rows)
        print(_describe(row), flush=True)
        del images
    return rows


def _ours(kind: str, preset: str, device: torch.device, args: Namespace) -> Callable:
    model = build(kind, preset, device, args.compile)
    if kind == "online":
        return lambda images: run_online(model, images, args.keyframes, args.chunk)
    return lambda images: model(images)


def _official(kind: str, args: Namespace, device: torch.device, missing: list[str]) -> Callable:
    name = "must3r" if kind == "online" else "Pi3"
    if name in missing:
        raise FileNotFoundError(f"no {name} checkout in {args.official_root}")
    if kind == "online":
        return official_online(args.size, device, args.keyframes, args.chunk)
    return official_all_to_all(device)


def _describe(row: dict) -> str:
    parts = [
        f"{row['model']:<11}{row['preset']:<14}{row['frames']:>5} frames {row['width']}x{row['height']} "
        f"{row['precision']}"
    ]
    for side in ("ours", "official"):
        r = row.get(side)
        if r is not None:
            parts.append(f"{side} " + (f"{r['min_seconds']:.2f} s" if "min_seconds" in r else str(r)[:80]))
    return "  ".join(parts) + f"  (paper {row['paper_seconds_100_frames']} s)"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=["online", "all_to_all"], choices=["online", "all_to_all"])
    p.add_argument("--presets", nargs="+", default=None, help="one per model (default: official)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--pi3-frames", type=int, default=None, help="default: --frames")
    p.add_argument("--size", type=int, default=512, help="long side (height = 3/4 of it)")
    p.add_argument("--keyframes", type=int, default=20)
    p.add_argument("--chunk", type=int, default=20)
    p.add_argument("--dtype", choices=["bf16", "fp32"], default="bf16")
    p.add_argument("--sdpa", choices=["flash", "math", "default"], default="flash")
    p.add_argument("--compile", action="store_true")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cuda")
    p.add_argument(
        "--official-root", default=None, help="checkouts of naver/must3r (+ dust3r, croco), yyfz/Pi3"
    )
    p.add_argument("--extra-path", nargs="*", default=[], help="folders put on sys.path (roma, einops, ...)")
    p.add_argument("-o", "--output", default="benchmarks/results/gpu_timing.json")
    return p


def machine(device: torch.device) -> dict:
    from pano3d.utils.machine import machine_info

    info = machine_info()
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def run_stage(ctx) -> None:
    """Stage `timing` of benchmarks/gpu_check.py: the paper's sizes on the GPU, tiny on the CPU."""
    sizes = ["--presets", "tiny", "tiny", "--frames", "2", "--size", "64", "--warmup", "0", "--repeats", "1"]
    argv = ["--device", ctx.device, *(sizes if ctx.quick else ["--warmup", "1", "--repeats", "2"])]
    if ctx.args.official_root:
        argv += ["--official-root", ctx.args.official_root, "--extra-path", *ctx.args.extra_path]
    args = parser().parse_args(argv)
    device = torch.device(args.device)
    ctx.record({"machine": machine(device), "official_root": args.official_root})
    rows = time_models(args, deadline=ctx.deadline - 5, on_row=lambda rows: ctx.record({"rows": rows}))
    for row in rows:
        ctx.check(f"{row['model']} timed", "min_seconds" in row["ours"])
        if args.official_root:
            ctx.check(f"{row['model']} official timed", "min_seconds" in row.get("official", {}))


def main() -> None:
    args = parser().parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("no CUDA device: this benchmark needs a GPU (use --device cpu for a smoke run)")
    rows = time_models(args)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine(device), "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
