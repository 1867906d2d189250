"""Does bf16 autocast change the segmentation? fp32 vs bf16 predictions on the demo scene(s).

Runs `pano3d demo`'s scene (held-out seed base 3_000_017, 24 frames at the model's resolution) or
several of them through the default model (or `--model`) twice, in fp32 and under bf16 autocast,
and reports per scene: the fraction of pixels whose semantic class is the same, the fraction whose
instance id is the same (ids are query ids, so they are comparable across runs), the max relative
error of the points, the 2D mIoU of each run against the ground truth, and both run times.

    python benchmarks/bf16_segmentation.py [--model pano3d-synth-small] [--scenes 3] \
        -o benchmarks/results/bf16_segmentation.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from pano3d.utils.machine import machine_info


def compare_scene(model, scene, precision_names=("fp32", "bf16")) -> dict:
    from pano3d.eval.semantic import evaluate_labels
    from pano3d.inference.predictor import PredictOptions, Predictor

    runs, seconds = {}, {}
    for precision in precision_names:
        start = time.perf_counter()
        options = PredictOptions(precision=precision, progress=False)
        runs[precision] = Predictor(model, options).predict(list(scene.images))
        seconds[precision] = time.perf_counter() - start
    a, b = runs["fp32"], runs["bf16"]
    # predicted indices are into the model's classes, ground truth into the scene's: match by name
    names = scene.class_names
    to_scene = np.array([names.index(n) if n in names else -1 for n in model.class_names])
    miou = {}
    for name, run in runs.items():
        predicted = np.where(run.semantic >= 0, to_scene[np.clip(run.semantic, 0, None)], -1)
        classes = range(len(scene.class_names))
        miou[name] = evaluate_labels(scene.semantic, predicted, classes, scene.class_names).miou
    scale = float(np.abs(a.points).max()) or 1.0
    return {
        "scene": scene.name,
        "pixels": int(a.semantic.size),
        "semantic_agreement": float((a.semantic == b.semantic).mean()),
        "instance_agreement": float((a.instance == b.instance).mean()),
        "points_max_rel_err": float(np.abs(a.points - b.points).max() / scale),
        "miou2d": miou,
        "seconds": seconds,
    }


def main() -> None:
    from pano3d.cli.demo import DEFAULT_MODEL, DEMO_SEED_BASE
    from pano3d.data.synth.generate import generate_scene, scene_seed
    from pano3d.model import Pano3D
    from pano3d.runtime.precision import probe_bf16

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=DEFAULT_MODEL)
    parser.add_argument("--scenes", type=int, default=1, help="demo scenes 0 .. N-1")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("-o", "--output", default="benchmarks/results/bf16_segmentation.json")
    args = parser.parse_args()
    import torch

    if not probe_bf16(torch.device("cpu")):
        raise SystemExit("bf16 autocast is not supported on this CPU: nothing to compare")
    model = Pano3D.from_pretrained(args.model)
    side = model.default_resolution
    rows = []
    header = ("scene", "semantic =", "instance =", "points rel", "mIoU fp32", "mIoU bf16")
    print(f"{header[0]:<12}" + "".join(f"{h:>11}" for h in header[1:]))
    for index in range(args.scenes):
        scene = generate_scene(
            scene_seed(DEMO_SEED_BASE, index), frames=args.frames, size=(side, side), name=f"demo_{index:04d}"
        )
        row = compare_scene(model, scene)
        rows.append(row)
        cells = [f"{100 * row['semantic_agreement']:.2f}%", f"{100 * row['instance_agreement']:.2f}%"]
        cells += [f"{row['points_max_rel_err']:.1e}"]
        cells += [f"{100 * row['miou2d'][p]:.1f}%" for p in ("fp32", "bf16")]
        print(f"{row['scene']:<12}" + "".join(f"{c:>11}" for c in cells))
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {"machine": machine_info(), "model": args.model, "rows": rows, "load_average": os.getloadavg()}
    out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
