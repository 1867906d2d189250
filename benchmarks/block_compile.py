"""One MUSt3R-size encoder block, interleaved: the official Block vs ours eager vs ours torch.compile.

Sides (fp32 inference, random weights shared through the state_dict): `official` (naver/must3r's
`Block` with its RoPE100, when `--official-root` holds the checkout), ours eager with MKL or
oneDNN linears (`mkl`, `onednn`), and ours through `torch.compile` (inductor's CPU backend:
`compile` = default options, `freeze` = `freezing=True`, weights folded as constants). Each
compiled side reports its compile time (the first call). Rounds run every side once in turn;
min and median per side; max |side - reference| / max |reference|, the reference being the
official block (or ours eager MKL without it). The load average is printed before and after.

    python benchmarks/block_compile.py --official-root /tmp/official --extra-path /tmp/offdeps \
        /tmp/offstub --frames 2 --rounds 6 --sides mkl onednn compile freeze --threads 1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from functools import partial
from pathlib import Path

import torch
import torch._inductor.config as inductor_config
from torch import nn

from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.transformer_block import TransformerBlock
from pano3d.runtime.linear_modes import linear_mode
from pano3d.runtime.workload import grid_positions

SIDES = ("mkl", "onednn", "compile", "freeze")


def official_block(root: Path, extra: list[str], dim: int, heads: int) -> nn.Module | None:
    """naver/must3r's encoder `Block` (RoPE100, LayerNorm eps 1e-6), or None if not importable."""
    for path in [*extra, root / "must3r"]:
        if str(path) not in sys.path:
            sys.path.insert(0, str(path))
    try:
        from must3r.model.blocks.layers import Block
        from must3r.model.blocks.pos_embed import get_pos_embed
    except ImportError:
        return None
    norm = partial(nn.LayerNorm, eps=1e-6)
    return Block(dim, heads, pos_embed=get_pos_embed("RoPE100"), mlp_ratio=4, qkv_bias=True, norm_layer=norm)


def build_side(side: str, block: TransformerBlock, x: torch.Tensor, pos: torch.Tensor):
    """(call, compile seconds) for one side; the eager sides keep their linear mode switched on."""
    if side in ("mkl", "onednn"):
        linear_mode(block, side).__enter__()  # left on for the process (the module is this side's own)
        return (lambda: block(x, pos)), 0.0
    torch._dynamo.reset()
    inductor_config.freezing = side == "freeze"
    compiled = torch.compile(block, dynamic=False)
    start = time.perf_counter()
    compiled(x, pos)
    return (lambda: compiled(x, pos)), time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official-root", type=Path, default=Path("/tmp/official"))
    parser.add_argument("--extra-path", nargs="*", default=[], help="folders put on sys.path (deps)")
    parser.add_argument("--frames", type=int, default=2, help="frames of 14 x 14 tokens")
    parser.add_argument("--dim", type=int, default=1024)
    parser.add_argument("--heads", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--sides", nargs="+", default=list(SIDES), choices=SIDES)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("-o", "--output", type=Path, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    reference = official_block(args.official_root, args.extra_path, args.dim, args.heads)
    state = (reference or TransformerBlock(args.dim, args.heads, rope=RoPE2D())).eval().state_dict()
    x = torch.randn(args.frames, 196, args.dim)
    pos = grid_positions((14, 14), args.frames)
    calls, compile_s = {}, {}
    with torch.inference_mode():
        if reference is not None:
            calls["official"] = lambda: reference(x, pos)
        for side in args.sides:
            block = TransformerBlock(args.dim, args.heads, rope=RoPE2D()).eval()
            block.load_state_dict(state, strict=True)
            calls[side], compile_s[side] = build_side(side, block, x, pos)
        want = next(iter(calls.values()))()
        errors = {k: float((f() - want).abs().max() / want.abs().max()) for k, f in calls.items()}
        times: dict[str, list[float]] = {k: [] for k in calls}
        load_before = os.getloadavg()
        for _ in range(args.rounds):
            for side, call in calls.items():
                start = time.perf_counter()
                call()
                times[side].append(time.perf_counter() - start)
        load_after = os.getloadavg()
    base = min(next(iter(times.values())))
    print(f"threads {torch.get_num_threads()} {torch.backends.cpu.get_cpu_capability()} load {load_before}")
    for side, runs in times.items():
        median = sorted(runs)[len(runs) // 2]
        print(
            f"{side:<9} min {min(runs) * 1e3:8.1f} ms  median {median * 1e3:8.1f} ms  "
            f"x first {base / min(runs):5.2f}  rel err {errors[side]:.1e}  "
            f"compile {compile_s.get(side, 0):.1f} s"
        )
    print(f"load after {load_after}")
    if args.output:
        from pano3d.utils.machine import machine_info

        record = {
            "machine": machine_info(), "frames": args.frames, "dim": args.dim, "times_s": times,
            "rel_err": errors, "compile_s": compile_s, "load_average": [load_before, load_after],
        }  # fmt: skip
        args.output.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
