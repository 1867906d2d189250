"""Where one transformer block spends its CPU time: torch.profiler table per float32 linear kernel.

A MUSt3R-size encoder block (1024 wide, 16 heads, 2D RoPE) on `--frames` x 14 x 14 tokens, random
weights, fp32 inference; one warm-up call, then `--calls` profiled calls per linear kernel that runs
here (MKL, oneDNN, numpy's BLAS: `pano3d.runtime.linear_modes`). numpy's GEMMs are invisible to the
profiler: under `numpy` they are the gap between the block's total and its listed ops. Prints the
load average and the CPU capability next to the tables, and each kernel's time per call.

    python benchmarks/block_profile.py --frames 10 --calls 2
"""

from __future__ import annotations

import argparse
import os
import time

import torch
from torch.profiler import ProfilerActivity, profile

from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.transformer_block import TransformerBlock
from pano3d.runtime.linear_modes import float32_kernels, linear_mode
from pano3d.runtime.workload import grid_positions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--dim", type=int, default=1024)
    parser.add_argument("--heads", type=int, default=16)
    parser.add_argument("--calls", type=int, default=2)
    parser.add_argument("--rows", type=int, default=12)
    args = parser.parse_args()
    torch.manual_seed(0)
    block = TransformerBlock(args.dim, args.heads, rope=RoPE2D()).eval()
    x = torch.randn(args.frames, 196, args.dim)
    pos = grid_positions((14, 14), args.frames)
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"load {os.getloadavg()} threads {torch.get_num_threads()} {capability}")
    for mode in float32_kernels():
        with linear_mode(block, mode), torch.inference_mode():
            block(x, pos)
            start = time.perf_counter()
            for _ in range(args.calls):
                block(x, pos)
            per_call = (time.perf_counter() - start) / args.calls
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(args.calls):
                    block(x, pos)
        print(f"\n{mode} linears: {per_call * 1000:.1f} ms per call (unprofiled)")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))


if __name__ == "__main__":
    main()
