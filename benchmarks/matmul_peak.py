"""Measured matmul peak of this machine per dtype: the denominator of every roofline fraction.

Each dtype is measured several ways and its peak is the best of them:
  matmul        torch.matmul of two 2048² matrices
  linear        F.linear at the ViT-L MLP shape (1960 tokens × 1024 -> 4096), weights (out, in) as
                nn.Linear holds them; float32 goes to MKL sgemm, bfloat16 to oneDNN
  linear_onednn the same through oneDNN's linear (`pano3d.layers.onednn_linear`, dense weight)
  linear_packed the same with the weight reordered once (prepacked)
  autocast      F.linear on float32 tensors under CPU bf16 autocast (casts included)

GFLOP/s are reported from wall time and from CPU (process) time / threads; on a machine shared with
other work the CPU-time figure is the better estimate of the unloaded peak. The load average is
recorded with the result.

    python benchmarks/matmul_peak.py [--repeats 10] [-o benchmarks/results/matmul_peak.json]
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

from pano3d.layers.onednn_linear import onednn_linear_supported
from pano3d.utils.machine import machine_info

LINEAR_SHAPE = (1960, 1024, 4096)  # rows (10 frames × 196 tokens), in, out


def _rate(fn: Callable[[], torch.Tensor], flops: float, repeats: int) -> tuple[float, float]:
    """(GFLOP/s by wall time, GFLOP/s by CPU time / threads) of `fn` after two warm-up calls."""
    with torch.inference_mode():
        for _ in range(2):
            fn()
        start, cpu = time.perf_counter(), time.process_time()
        for _ in range(repeats):
            fn()
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    total = flops * repeats
    return total / elapsed / 1e9, total / (cpu / torch.get_num_threads()) / 1e9


def measure_all(repeats: int, square: int) -> dict[str, tuple[float, float]]:
    generator = torch.Generator().manual_seed(0)
    a, b = torch.randn(square, square, generator=generator), torch.randn(square, square, generator=generator)
    rows, fan_in, fan_out = LINEAR_SHAPE
    x, w = torch.randn(rows, fan_in, generator=generator), torch.randn(fan_out, fan_in, generator=generator)
    square_flops, linear_flops = 2.0 * square**3, 2.0 * rows * fan_in * fan_out
    results = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        ad, bd, xd, wd = a.to(dtype), b.to(dtype), x.to(dtype), w.to(dtype)
        results[f"{name}_matmul"] = _rate(lambda ad=ad, bd=bd: ad @ bd, square_flops, repeats)
        results[f"{name}_linear"] = _rate(lambda xd=xd, wd=wd: F.linear(xd, wd), linear_flops, repeats)
        if onednn_linear_supported(dtype):
            results[f"{name}_linear_onednn"] = _rate(
                lambda xd=xd, wd=wd: torch.ops.mkldnn._linear_pointwise(xd, wd, None, "none", [], ""),
                linear_flops,
                repeats,
            )
            packed = torch.ops.mkldnn._reorder_linear_weight(wd, None)
            results[f"{name}_linear_packed"] = _rate(
                lambda xd=xd, p=packed: torch.ops.mkldnn._linear_pointwise(xd, p, None, "none", [], ""),
                linear_flops,
                repeats,
            )

    def autocast_linear() -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return F.linear(x, w)

    results["bf16_autocast"] = _rate(autocast_linear, linear_flops, repeats)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048, help="side of the square matmul")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("-o", "--output", default="benchmarks/results/matmul_peak.json")
    args = parser.parse_args()
    load_before = os.getloadavg()
    measured = measure_all(args.repeats, args.size)
    threads = torch.get_num_threads()
    print(f"{'method':<20}{'GFLOP/s wall':>13}{'GFLOP/s cpu':>12}   ({threads} threads)")
    for name, (wall, cpu) in measured.items():
        print(f"{name:<20}{wall:>13.1f}{cpu:>12.1f}")
    best = {name: max(wall, cpu) for name, (wall, cpu) in measured.items()}
    peaks = {
        dtype: max(v for k, v in best.items() if k.startswith(dtype) and k != "bf16_autocast")
        for dtype in ("fp32", "bf16")
    }
    peaks["bf16_autocast"] = best["bf16_autocast"]
    print("peak (best method): " + ", ".join(f"{k} {v:.1f}" for k, v in peaks.items()))
    print(f"load average before {load_before}, after {os.getloadavg()}")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "machine": machine_info(),
        "square_size": args.size,
        "linear_shape": LINEAR_SHAPE,
        "repeats": args.repeats,
        "gflops": peaks,
        "gflops_wall": {k: v[0] for k, v in measured.items()},
        "gflops_cpu": {k: v[1] for k, v in measured.items()},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }
    out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
