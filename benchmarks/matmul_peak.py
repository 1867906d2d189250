"""Measured matmul peak of this machine per dtype: the denominator of every roofline fraction.

    python benchmarks/matmul_peak.py [--size 2048] [--repeats 10] [-o benchmarks/results/matmul_peak.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from pano3d.utils.machine import machine_info


def measure(size: int, dtype: torch.dtype, repeats: int, autocast: bool) -> float:
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    if not autocast:
        a, b = a.to(dtype), b.to(dtype)
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else torch.no_grad()
    with torch.no_grad(), ctx:
        for _ in range(2):
            a @ b
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        elapsed = time.perf_counter() - start
    return 2 * size**3 * repeats / elapsed / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("-o", "--output", default="benchmarks/results/matmul_peak.json")
    args = parser.parse_args()
    rows = {
        "fp32": measure(args.size, torch.float32, args.repeats, autocast=False),
        "bf16": measure(args.size, torch.bfloat16, args.repeats, autocast=False),
        "bf16_autocast": measure(args.size, torch.float32, args.repeats, autocast=True),
    }
    threads = torch.get_num_threads()
    print(f"{'dtype':<14}{'GFLOP/s':>10}   ({args.size}x{args.size} matmul, {threads} threads)")
    for name, gflops in rows.items():
        print(f"{name:<14}{gflops:>10.1f}")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine_info(), "size": args.size, "gflops": rows}, indent=2))


if __name__ == "__main__":
    main()
