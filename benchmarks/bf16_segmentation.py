"""Does a lower precision change the result? fp32 vs bf16 (or int8) predictions on held-out scenes.

Runs `pano3d demo`'s scene (held-out seed base 3_000_017, 24 frames at the model's resolution) or
several of them through the default model (or `--model`) twice, in fp32 (MKL linears) and in
`--precision` (bf16 autocast, or int8 dynamic linears), and reports per scene: the fraction of
pixels whose semantic class is the same, the fraction whose instance id is the same (ids are query
ids, so they are comparable across runs), the max and the norm relative error of the points, the
per-view depth AbsRel of each run against the ground truth (median-scaled, percent), the 2D mIoU of
each run against the ground truth, and both run times (interleaved with the load average).

    python benchmarks/bf16_segmentation.py [--model pano3d-synth-small] [--scenes 3] \
        [--precision bf16|int8] [--cameras auto|pointmaps|matches] -o RESULT.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from pano3d.inference.options import CAMERA_CHOICES
from pano3d.utils.machine import machine_info


def compare_scene(model, scene, precision_names=("fp32", "bf16"), cameras: str = "auto") -> dict:
    from pano3d.eval.depth import per_view_depth_metrics
    from pano3d.eval.semantic import evaluate_labels
    from pano3d.geometry.outliers import scene_sphere
    from pano3d.inference.predictor import PredictOptions, Predictor

    runs, seconds, load = {}, {}, {}
    for precision in precision_names:
        start = time.perf_counter()
        options = PredictOptions(precision=precision, progress=False, cameras=cameras)
        runs[precision] = Predictor(model, options).predict(list(scene.images))
        seconds[precision] = time.perf_counter() - start
        load[precision] = os.getloadavg()[0]
    a, b = runs[precision_names[0]], runs[precision_names[1]]
    # predicted indices are into the model's classes, ground truth into the scene's: match by name
    names = scene.class_names
    to_scene = np.array([names.index(n) if n in names else -1 for n in model.class_names])
    miou = {}
    for name, run in runs.items():
        predicted = np.where(run.semantic >= 0, to_scene[np.clip(run.semantic, 0, None)], -1)
        classes = range(len(scene.class_names))
        miou[name] = evaluate_labels(scene.semantic, predicted, classes, scene.class_names).miou
    # relative to the scene radius (95th-percentile distance to the median point), not to the
    # farthest point: a few stray points would make any error look small
    scale = scene_sphere(a.points.reshape(-1, 3))[1]
    error = np.linalg.norm(a.points - b.points, axis=-1) / scale
    depth = {
        name: per_view_depth_metrics(scene.depth, run.depth).abs_rel
        for name, run in runs.items()
        if run.depth is not None
    }
    return {
        "scene": scene.name,
        "precision": precision_names[1],
        "pixels": int(a.semantic.size),
        "semantic_agreement": float((a.semantic == b.semantic).mean()),
        "instance_agreement": float((a.instance == b.instance).mean()),
        "points_rel_err_p99": float(np.percentile(error, 99)),
        "points_rel_err_max": float(error.max()),
        "points_norm_rel_err": float(np.linalg.norm(a.points - b.points) / (np.linalg.norm(a.points) or 1.0)),
        "depth_abs_rel_percent": depth,
        "miou2d": miou,
        "seconds": seconds,
        "load_average_1min": load,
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
    parser.add_argument("--precision", choices=("bf16", "int8"), default="bf16")
    parser.add_argument(
        "--cameras",
        choices=CAMERA_CHOICES,
        default="auto",
        help="the prediction's cameras (auto: the model folder's; pointmaps: the network's own, which "
        "isolates the precision's effect on the network's outputs from the camera solver's)",
    )
    parser.add_argument("-o", "--output", default="benchmarks/results/bf16_segmentation.json")
    args = parser.parse_args()
    import torch

    from pano3d.runtime.linear_modes import int8_supported

    supported = probe_bf16(torch.device("cpu")) if args.precision == "bf16" else int8_supported()
    if not supported:
        raise SystemExit(f"{args.precision} does not run on this CPU: nothing to compare")
    low = args.precision
    model = Pano3D.from_pretrained(args.model)
    side = model.default_resolution
    rows = []
    header = ("scene", "semantic =", "instance =", "points p99", "AbsRel fp32", f"AbsRel {low}", "mIoU fp32")
    header += (f"mIoU {low}", "s fp32", f"s {low}")
    print(f"{header[0]:<12}" + "".join(f"{h:>11}" for h in header[1:]))
    for index in range(args.scenes):
        scene = generate_scene(
            scene_seed(DEMO_SEED_BASE, index), frames=args.frames, size=(side, side), name=f"demo_{index:04d}"
        )
        row = compare_scene(model, scene, ("fp32", low), args.cameras)
        rows.append(row)
        cells = [f"{100 * row['semantic_agreement']:.2f}%", f"{100 * row['instance_agreement']:.2f}%"]
        cells += [f"{row['points_rel_err_p99']:.1e}"]
        cells += [f"{row['depth_abs_rel_percent'].get(p, float('nan')) / 100:.4f}" for p in ("fp32", low)]
        cells += [f"{100 * row['miou2d'][p]:.1f}%" for p in ("fp32", low)]
        cells += [f"{row['seconds'][p]:.1f}" for p in ("fp32", low)]
        print(f"{row['scene']:<12}" + "".join(f"{c:>12}" for c in cells))
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "machine": machine_info(),
        "model": args.model,
        "precision": low,
        "cameras": args.cameras,
        "rows": rows,
        "load_average": os.getloadavg(),
    }
    out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
