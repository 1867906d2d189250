"""The numbers docs/outputs.md quotes, measured: the shipped model's recommended threshold and a
real-photo run (Pi3's `examples/house/`: 8 photos at 672x378) through the public API.

    python benchmarks/docs_numbers.py --house /path/to/Pi3/examples/house \
        -o benchmarks/results/docs_numbers.json

The photos are not in this repository (they are Pi3's, `yyfz/Pi3`); any folder of photos works.
Prints one JSON record: model threshold, working resolution, kept points, the cloud's extent, the
first frame's exported pose (the world frame of the online backbone), the precision note, and the
COLMAP model as pycolmap reads it (points, observations, mean track length, mean reprojection
error). Everything is computed by the package (`pano3d.predict`, `pano3d.save`); this file only
reads the results back.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

import pano3d
from pano3d.inference.postprocess import PostprocessConfig
from pano3d.model import Pano3D, read_provenance
from pano3d.prediction import Prediction
from pano3d.utils.machine import cpu_kind
from pano3d.utils.provenance import folder_hash, source_commit

MODEL = "pano3d-synth-small"


def colmap_figures(sparse: Path) -> dict:
    import pycolmap

    model = pycolmap.Reconstruction(str(sparse))
    observations = model.compute_num_observations()
    return {
        "points": model.num_points3D(),
        "observations": observations,
        "mean_track_length": observations / max(1, model.num_points3D()),
        "mean_reprojection_error_px": model.compute_mean_reprojection_error(),
    }


def cloud_figures(prediction: Prediction) -> dict:
    kept = prediction.confidence >= prediction.min_confidence
    points = prediction.points[kept & np.isfinite(prediction.points).all(axis=-1)].astype(np.float64)
    median = np.median(points, axis=0)
    distance = np.linalg.norm(points - median, axis=1)
    first = prediction.camera_poses[0].astype(np.float64)
    rotation = math.degrees(math.acos(float(np.clip((np.trace(first[:3, :3]) - 1) / 2, -1.0, 1.0))))
    return {
        "frames": prediction.num_frames,
        "size_wxh": [int(prediction.images.shape[2]), int(prediction.images.shape[1])],
        "kept_points": int(kept.sum()),
        "all_points": int(kept.size),
        "max_distance_from_median_point": float(distance.max()),
        "radius_p95": float(np.quantile(distance, 0.95)),
        "first_pose_translation": [round(float(v), 4) for v in first[:3, 3]],
        "first_pose_rotation_deg": rotation,
        "precision_notes": [n for n in prediction.notes if n.startswith("precision")],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--house", type=Path, required=True, help="a folder of photos (Pi3's examples/house)")
    parser.add_argument("--model", default=MODEL)
    parser.add_argument("--min-confidence", type=float, help="default: the model's recommendation")
    parser.add_argument("-o", "--output", type=Path, help="write the record as JSON")
    args = parser.parse_args(argv)
    model = Pano3D.from_pretrained(args.model)
    record = {
        "model": args.model,
        "model_folder_hash": folder_hash(Path(pano3d.__file__).parent / "weights" / MODEL)
        if args.model == MODEL else None,
        "model_min_confidence": model.config.min_confidence,
        "model_min_confidence_why": read_provenance(args.model).get("min_confidence"),
        "commit": source_commit(allow_uncommitted=True),
        "machine": {"cpu_kind": cpu_kind(), "python": platform.python_version()},
    }  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="pano3d-docs-") as tmp:
        post = PostprocessConfig(min_confidence=args.min_confidence)
        prediction = pano3d.predict(model, args.house, postprocess=post)  # as `pano3d predict HOUSE -o OUT`
        out = Path(pano3d.save(prediction, Path(tmp) / "out"))
        record["house"] = {**cloud_figures(prediction), "colmap": colmap_figures(out / "colmap/sparse/0")}
    text = json.dumps(record, indent=1)
    if args.output:
        args.output.write_text(text + "\n")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
