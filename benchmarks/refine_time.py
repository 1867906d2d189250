"""CPU time of `--refine` against the prediction's own on one folder of frames (docs/refine.md).

    pano3d synth /tmp/refine_24 --scenes 1 --frames 24 --seed 5100007 --no-mesh
    OMP_NUM_THREADS=2 python benchmarks/refine_time.py /tmp/refine_24/*/color --matcher sift

One warm-up prediction on two frames (the precision probe), then `pano3d.predict` and
`refine_prediction` (features on the full-size frames); wall and `time.process_time()` seconds.
"""

from __future__ import annotations

import argparse
import json
import time

import pano3d
from pano3d.inference.inputs import collect_inputs
from pano3d.inference.loading import load_model
from pano3d.refine import RefineOptions, refine_prediction


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--matcher", default="sift", choices=("sift", "xfeat", "auto"))
    args = parser.parse_args()
    frames = collect_inputs([args.folder])
    model = load_model(args.model)
    pano3d.predict(model, list(frames.images[:2]))
    wall, cpu = time.perf_counter(), time.process_time()
    prediction = pano3d.predict(model, frames)
    predict_wall, predict_cpu = time.perf_counter() - wall, time.process_time() - cpu
    wall, cpu = time.perf_counter(), time.process_time()
    _, report = refine_prediction(prediction, RefineOptions(matcher=args.matcher), frames.images)
    refine_wall, refine_cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(report.summary())
    print(
        json.dumps(
            {
                "frames": prediction.num_frames,
                "size": list(prediction.images.shape[1:3]),
                "predict_wall": predict_wall,
                "predict_cpu": predict_cpu,
                "refine_wall": refine_wall,
                "refine_cpu": refine_cpu,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
