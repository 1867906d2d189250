"""Online backbone vs the official MUSt3R CPU timing anchor (tests/fixtures/must3r/official_cpu_timing.json).

Same calls as the anchor: full-size random-weight model (official_224 preset), fp32, B=1,
10 frames 224x224 in [-1, 1]: encode all 10, one update with keyframes [0, 2, 4, 6, 8], one render
of all 10. Run 0 is cold, run 1 warm.

    python benchmarks/online_official_timing.py [--threads 2] [--preset official_224] \
        [-o benchmarks/results/online_official_timing.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

import torch

from pano3d.backbones.online import OnlineBackbone, online_preset, select_views

ANCHOR = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "must3r" / "official_cpu_timing.json"
STAGES = ("encoder_10_frames_s", "decoder_update_5_keyframes_s", "decoder_render_10_frames_s", "total_s")


def one_run(model: OnlineBackbone, images: torch.Tensor) -> dict[str, float]:
    keyframes = [0, 2, 4, 6, 8]
    with torch.inference_mode():
        start = time.perf_counter()
        enc = model.encode_normalized(images)
        t_enc = time.perf_counter()
        key_enc = select_views(enc, keyframes)
        memory, _ = model.update(key_enc)
        t_update = time.perf_counter()
        model.render(enc, memory)
        t_render = time.perf_counter()
    return {
        "encoder_10_frames_s": t_enc - start,
        "decoder_update_5_keyframes_s": t_update - t_enc,
        "decoder_render_10_frames_s": t_render - t_update,
        "total_s": t_render - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--preset", default="official_224")
    parser.add_argument("-o", "--output", default="benchmarks/results/online_official_timing.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = OnlineBackbone(online_preset(args.preset)).eval()
    images = torch.rand(1, 10, 3, 224, 224) * 2 - 1
    runs = [one_run(model, images) for _ in range(2)]
    anchor = json.loads(ANCHOR.read_text())
    print(f"{'stage':<32}{'ours cold':>10}{'ours warm':>10}{'official cold':>15}{'official warm':>15}")
    for stage in STAGES:
        print(
            f"{stage:<32}{runs[0][stage]:>10.2f}{runs[1][stage]:>10.2f}"
            f"{anchor['runs'][0][stage]:>15.2f}{anchor['runs'][1][stage]:>15.2f}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MiB (official {anchor['peak_rss_MiB']:.0f} MiB)")
    print(f"load average (1, 5, 15 min) after the runs: {os.getloadavg()}; other processes distort timings")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "preset": args.preset,
                "threads": args.threads,
                "runs": runs,
                "peak_rss_MiB": peak,
                "load_average_after": os.getloadavg(),
                "official": anchor["runs"],
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
