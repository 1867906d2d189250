"""FLOPs of the official-size backbones' forward passes and the fraction of the matmul peak reached.

FLOPs are counted with `torch.utils.flop_counter.FlopCounterMode` on the meta device (nothing is
allocated or computed): it counts matmul / addmm / bmm / convolution / SDPA (2 FLOPs per
multiply-add) and ignores elementwise work (norms, GELU, RoPE, softmax inside the count of SDPA
only as its two matmuls). The sequences are those of `official_compare.py`:
  online (official_224): encode 10 frames 224x224 + update with 5 keyframes + render 10;
  all_to_all (official): one forward over 4 frames 224x224.

The achieved rate is FLOPs / time, with the time read from an `official_compare.py` JSON (min over
repeats of wall time, and of CPU time / threads, the better estimate on a loaded machine), divided
by the matmul peak of `matmul_peak.py` per dtype (fp32, bf16).

    python benchmarks/roofline.py --compare benchmarks/results/official_compare.json \
        --peak benchmarks/results/matmul_peak.json -o benchmarks/results/roofline.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode


@contextlib.contextmanager
def _meta_autocast():
    """`torch.autocast("meta", ...)` raises; the model's fp32 islands become no-ops on meta."""
    real = torch.autocast

    def patched(device_type, *args, **kwargs):
        return contextlib.nullcontext() if device_type == "meta" else real(device_type, *args, **kwargs)

    torch.autocast = patched
    try:
        yield
    finally:
        torch.autocast = real


def count_online(frames: int = 10, size: int = 224, preset: str = "official_224") -> dict:
    from pano3d.backbones.online import OnlineBackbone, online_preset, select_views

    with torch.device("meta"):
        model = OnlineBackbone(online_preset(preset)).eval()
        images = torch.empty(1, frames, 3, size, size)
    counts = {}
    with torch.inference_mode():
        with FlopCounterMode(display=False) as fc:
            enc = model.encode_normalized(images)
        counts["encoder"] = fc.get_total_flops()
        with FlopCounterMode(display=False) as fc:
            memory, _ = model.update(select_views(enc, list(range(0, frames, 2))))
        counts["update"] = fc.get_total_flops()
        with FlopCounterMode(display=False) as fc:
            model.render(enc, memory)
        counts["render"] = fc.get_total_flops()
    counts["total"] = sum(counts.values())
    return counts


def count_all_to_all(frames: int = 4, size: int = 224, preset: str = "official") -> dict:
    from pano3d.backbones.all_to_all import AllToAllBackbone, all_to_all_preset

    size = size // 14 * 14
    with torch.device("meta"):
        model = AllToAllBackbone(all_to_all_preset(preset)).eval()
        images = torch.empty(1, frames, 3, size, size)
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        model(images)
    return {"total": fc.get_total_flops()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", default="benchmarks/results/official_compare.json")
    parser.add_argument("--peak", default="benchmarks/results/matmul_peak.json")
    parser.add_argument("-o", "--output", default="benchmarks/results/roofline.json")
    args = parser.parse_args()
    with _meta_autocast():
        flops = {"must3r": count_online(), "pi3": count_all_to_all()}
    print("FLOPs (FlopCounterMode, meta device):")
    for name, c in flops.items():
        print(f"  {name:<7}" + "  ".join(f"{k} {v / 1e9:.1f} GFLOP" for k, v in c.items()))
    rows = []
    compare_path, peak_path = Path(args.compare), Path(args.peak)
    if compare_path.is_file() and peak_path.is_file():
        compare = json.loads(compare_path.read_text())
        peak = json.loads(peak_path.read_text())["gflops"]
        threads = compare.get("threads", 1)
        print(f"\n{'model':<8}{'side':<17}{'GFLOP/s wall':>13}{'GFLOP/s cpu':>12}{'peak':>8}"
              f"{'% wall':>8}{'% cpu':>7}")  # fmt: skip
        for result in compare["results"]:
            total = flops[result["model"]]["total"]
            for side, row in result["sides"].items():
                dtype_peak = peak["bf16" if side.endswith("bf16") else "fp32"]
                wall = total / row["min_wall_s"] / 1e9
                cpu = total / (row["min_cpu_s"] / threads) / 1e9
                rows.append(
                    {
                        "model": result["model"],
                        "side": side,
                        "gflops_wall": wall,
                        "gflops_cpu": cpu,
                        "peak_gflops": dtype_peak,
                        "fraction_wall": wall / dtype_peak,
                        "fraction_cpu": cpu / dtype_peak,
                    }
                )
                print(f"{result['model']:<8}{side:<17}{wall:>13.1f}{cpu:>12.1f}{dtype_peak:>8.1f}"
                      f"{100 * wall / dtype_peak:>7.0f}%{100 * cpu / dtype_peak:>6.0f}%")  # fmt: skip
    else:
        print(f"({compare_path} or {peak_path} missing: FLOPs only)")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"flops": flops, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
