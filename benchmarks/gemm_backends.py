"""float32 linear kernels of this machine, shape by shape: MKL (`F.linear`), oneDNN, numpy's BLAS.

The shapes are the linears of the official-size models at 224² (rows = frames × 196 tokens): ViT-L
encoder qkv / proj / MLP, MUSt3R decoder (768 wide), and one frame's worth of rows. Each kernel
computes x (rows, in) @ w.T + b on the same tensors; the rounds are interleaved (mkl, onednn, numpy,
mkl, ...) so that a background load hits every kernel alike, and each reports the best of its
rounds in GFLOP/s. The max |difference| to MKL is recorded too (the kernels must agree to float32
rounding).

    python benchmarks/gemm_backends.py --threads 1 -o benchmarks/results/gemm_backends_<kind>_1thread.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from pano3d.layers.blas_linear import _blas_linear, blas_label, blas_linear_supported, blas_threads
from pano3d.layers.onednn_linear import _onednn_matmul, onednn_linear_supported
from pano3d.utils.machine import machine_info

SHAPES = [  # rows, in, out
    (1960, 1024, 3072),  # ViT-L qkv, 10 frames
    (1960, 1024, 1024),  # ViT-L attention proj
    (1960, 1024, 4096),  # ViT-L MLP fc1
    (1960, 4096, 1024),  # ViT-L MLP fc2
    (2940, 768, 3072),  # MUSt3R decoder MLP fc1, 15 views
    (2940, 3072, 768),  # MUSt3R decoder MLP fc2
    (196, 1024, 1024),  # one frame
]


def _best_seconds(fn: Callable[[], torch.Tensor], calls: int) -> float:
    fn()
    best = float("inf")
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def kernels(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> dict[str, Callable[[], torch.Tensor]]:
    found = {"mkl": lambda: F.linear(x, w, b)}
    if onednn_linear_supported(torch.float32):
        found["onednn"] = lambda: _onednn_matmul(x, w, b)
    if blas_linear_supported():
        found["numpy"] = lambda: _blas_linear(x, w, b)
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="torch and BLAS threads (default: torch's)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("-o", "--output", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    generator = torch.Generator().manual_seed(0)
    rows_out = []
    with torch.inference_mode(), blas_threads(torch.get_num_threads()):
        for rows, fan_in, fan_out in SHAPES:
            x = torch.randn(rows, fan_in, generator=generator)
            w = torch.randn(fan_out, fan_in, generator=generator) / fan_in**0.5
            b = torch.randn(fan_out, generator=generator)
            flops = 2.0 * rows * fan_in * fan_out
            calls = 3 if rows > 1000 else 20
            found = kernels(x, w, b)
            reference = found["mkl"]()
            seconds = {name: [] for name in found}
            for _ in range(args.rounds):
                for name, fn in found.items():
                    seconds[name].append(_best_seconds(fn, calls))
            gflops = {name: flops / min(s) / 1e9 for name, s in seconds.items()}
            diff = {
                name: float((fn() - reference).abs().max() / reference.abs().max())
                for name, fn in found.items()
            }
            rows_out.append({"shape": [rows, fan_in, fan_out], "gflops": gflops, "max_rel_diff_vs_mkl": diff})
            print(
                f"{rows:>5} x {fan_in:>4} -> {fan_out:>4}  "
                + "  ".join(f"{k} {v:6.1f}" for k, v in gflops.items())
            )
    totals = {}
    total_flops = sum(2.0 * r * i * o for r, i, o in SHAPES)
    for name in rows_out[0]["gflops"]:
        total_seconds = sum(
            2.0 * r * i * o / row["gflops"][name] / 1e9 for (r, i, o), row in zip(SHAPES, rows_out)
        )
        totals[name] = total_flops / total_seconds / 1e9
    print("all shapes: " + ", ".join(f"{k} {v:.1f} GFLOP/s" for k, v in totals.items()))
    record = {
        "machine": machine_info(),
        "threads": torch.get_num_threads(),
        "numpy_blas": blas_label(),
        "rounds": args.rounds,
        "shapes": rows_out,
        "all_shapes_gflops": totals,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
