"""Time of `--refine` against the prediction's own, per sequence length, and where it goes.

    pano3d synth /tmp/refine_96 --scenes 1 --frames 96 --seed 5100007 --no-mesh
    OMP_NUM_THREADS=1 python benchmarks/refine_time.py /tmp/refine_96/*/color --frames 24 48 96 \
        -o benchmarks/results/refine_time.json

For each count N: the first N frames of the folder; `pano3d.predict` (after one warm-up call on
two frames: the precision probe) and `refine_prediction` with the full-size frames (what
`predict --refine` runs), each timed by wall clock and `time.process_time()` (CPU seconds of all
threads). The refinement runs under cProfile; its stages are the cumulative times of the
package's step functions (pairs, matching + verification, tracks, the adjustment rounds from the
model's cameras, incremental mapping, the dense re-build). The CPU flags and the load average are
recorded: on a shared machine the wall clock is an upper bound.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import time
from pathlib import Path

import pano3d
from pano3d.inference.inputs import collect_inputs
from pano3d.inference.loading import load_model
from pano3d.refine import RefineOptions, refine_prediction
from pano3d.utils.machine import machine_info

# stage -> (module file, function) inside pano3d/refine, as cProfile names them
STAGES = {
    "covisibility pairs": ("pairs.py", "covisibility"),
    "features + matching + verification": ("refine.py", "match_frames"),
    "  of which: fundamental-matrix RANSAC": ("verify.py", "verified_matches"),
    "tracks": ("tracks.py", "build_tracks"),
    "bundle adjustment rounds (both starts)": ("bundle.py", "adjust"),
    "incremental mapping (mapper only)": ("mapping.py", "incremental_mapping"),
    "dense re-build": ("refine.py", "rebuild"),
}


def stage_seconds(profile: cProfile.Profile) -> dict[str, float]:
    """Cumulative seconds of each `STAGES` function in the profile (0 when it did not run)."""
    stats = pstats.Stats(profile).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    out = {}
    for stage, (file, name) in STAGES.items():
        out[stage] = sum(
            v[3] for (path, _, func), v in stats.items()
            if func == name and Path(path).name == file and "refine" in Path(path).parts
        )  # fmt: skip
    return out


def timed(fn, *args):
    """(fn(*args), wall seconds, CPU seconds of the process)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn(*args)
    return result, time.perf_counter() - wall, time.process_time() - cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--matcher", default="sift", choices=("sift", "xfeat", "auto"))
    parser.add_argument("--frames", type=int, nargs="+", default=[24], help="sequence lengths (first N)")
    parser.add_argument("-o", "--output", type=Path, help="write the rows as JSON")
    args = parser.parse_args()
    frames = collect_inputs([args.folder])
    if max(args.frames) > len(frames.images):
        parser.error(f"{args.folder} has {len(frames.images)} frames, fewer than {max(args.frames)}")
    model = load_model(args.model)
    pano3d.predict(model, list(frames.images[:2]))
    info = machine_info()
    rows = []
    for count in args.frames:
        images = list(frames.images[:count])
        prediction, predict_wall, predict_cpu = timed(pano3d.predict, model, images)
        profile = cProfile.Profile()
        options = RefineOptions(matcher=args.matcher)
        (_, report), refine_wall, refine_cpu = timed(
            profile.runcall, refine_prediction, prediction, options, images
        )
        row = {
            "frames": count,
            "size": list(prediction.images.shape[1:3]),
            "input_size": list(images[0].shape[:2]),
            "predict_wall": predict_wall,
            "predict_cpu": predict_cpu,
            "refine_wall": refine_wall,
            "refine_cpu": refine_cpu,
            "refine_over_predict_wall": refine_wall / predict_wall,
            "refine_over_predict_cpu": refine_cpu / predict_cpu,
            "refine_cpu_per_frame": refine_cpu / count,
            "stages_wall": stage_seconds(profile),
            "report": report.to_dict(),
            "load_average": os.getloadavg(),
        }
        rows.append(row)
        line = f"{count} frames: predict {predict_wall:.1f} s ({predict_cpu:.1f} CPU s), refine "
        print(line + f"{refine_wall:.1f} s ({refine_cpu:.1f} CPU s); {report.summary()}", file=sys.stderr)
    result = {
        "model": args.model,
        "matcher": args.matcher,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "cpu_model": info["cpu_model"],
        "cpu_flags": info["cpu_flags"],
        "torch_threads": info["torch_threads"],
        "rows": rows,
    }
    text = json.dumps(result, indent=1)
    if args.output:
        args.output.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
