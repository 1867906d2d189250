"""Measured matmul peak of this machine per dtype: the denominator of every roofline fraction.

Reports GFLOP/s from wall time and from CPU (process) time / threads; on a machine shared with
other work the CPU-time figure is the better estimate of the unloaded peak. The load average is
recorded with the result.

    python benchmarks/matmul_peak.py [--size 2048] [--repeats 10] [-o benchmarks/results/matmul_peak.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from pano3d.utils.machine import machine_info


def measure(size: int, dtype: torch.dtype, repeats: int, autocast: bool) -> tuple[float, float]:
    """(GFLOP/s by wall time, GFLOP/s by CPU time / threads)."""
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    if not autocast:
        a, b = a.to(dtype), b.to(dtype)
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else torch.no_grad()
    with torch.no_grad(), ctx:
        for _ in range(2):
            a @ b
        start, cpu = time.perf_counter(), time.process_time()
        for _ in range(repeats):
            a @ b
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    flops = 2 * size**3 * repeats
    return flops / elapsed / 1e9, flops / (cpu / torch.get_num_threads()) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("-o", "--output", default="benchmarks/results/matmul_peak.json")
    args = parser.parse_args()
    load_before = os.getloadavg()
    both = {
        "fp32": measure(args.size, torch.float32, args.repeats, autocast=False),
        "bf16": measure(args.size, torch.bfloat16, args.repeats, autocast=False),
        "bf16_autocast": measure(args.size, torch.float32, args.repeats, autocast=True),
    }
    threads = torch.get_num_threads()
    print(f"{'dtype':<14}{'GFLOP/s wall':>13}{'GFLOP/s cpu':>12}   ({args.size}^2, {threads} threads)")
    for name, (wall, cpu) in both.items():
        print(f"{name:<14}{wall:>13.1f}{cpu:>12.1f}")
    print(f"load average before {load_before}, after {os.getloadavg()}")
    # `gflops` (the roofline denominator) is the better of the two estimates
    rows = {name: max(wall, cpu) for name, (wall, cpu) in both.items()}
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "machine": machine_info(),
        "size": args.size,
        "repeats": args.repeats,
        "gflops": rows,
        "gflops_wall": {k: v[0] for k, v in both.items()},
        "gflops_cpu": {k: v[1] for k, v in both.items()},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }
    out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
