"""Camera accuracy with and without `--refine` on held-out procedural scenes (docs/refine.md).

    python benchmarks/refine_synth.py --scenes 4 --frames 8 --size 224x168 --seed 5000011
    python benchmarks/refine_synth.py --perturb 10,30,1.3 ...   # exact depth, perturbed cameras

Default: the shipped model predicts each scene (`pano3d.predict`), then `refine_prediction` refines
that prediction. With --perturb LO,HI,F the "model" is instead the scene's exact depth lifted by
cameras rotated LO..HI degrees and with focal x F (tests/support/refine_support.py).
Measurements (own, simple; the `cameras` branch's protocol is not merged): per frame pair the
relative rotation error and the relative translation-direction error (degrees), their medians and
the share of pairs under 5 degrees (RRA@5 / RTA@5, over all frames: an unregistered frame counts with
the model's pose), and the focal error |f/W - f_gt/W_gt| / (f_gt/W_gt) in percent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from pano3d.data.synth.generate import generate_scene, parse_size, scene_seed  # noqa: E402
from pano3d.refine import RefineOptions, refine_prediction  # noqa: E402


def pair_errors(poses: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P,) relative rotation and translation-direction errors in degrees over all pairs i < j."""
    rot, trans = [], []
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            r = poses[j, :3, :3].T @ poses[i, :3, :3]
            g = truth[j, :3, :3].T @ truth[i, :3, :3]
            rot.append(np.degrees(np.arccos(np.clip((np.trace(r.T @ g) - 1) / 2, -1, 1))))
            t = poses[j, :3, :3].T @ (poses[i, :3, 3] - poses[j, :3, 3])
            h = truth[j, :3, :3].T @ (truth[i, :3, 3] - truth[j, :3, 3])
            cos = t @ h / max(np.linalg.norm(t) * np.linalg.norm(h), 1e-12)
            trans.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.asarray(rot), np.asarray(trans)


def camera_numbers(prediction, scene) -> dict[str, float]:
    poses = prediction.camera_poses.astype(np.float64)
    rot, trans = pair_errors(poses, scene.camera_poses)
    width = prediction.images.shape[2]
    gt_width = scene.images.shape[2]
    focal = prediction.intrinsics[:, 0, 0] / width
    gt_focal = scene.intrinsics[:, 0, 0] / gt_width
    return {
        "rot_median": float(np.median(rot)),
        "rra5": float((rot < 5).mean() * 100),
        "trans_median": float(np.median(trans)),
        "rta5": float((trans < 5).mean() * 100),
        "focal_error_pct": float(np.mean(np.abs(focal / gt_focal - 1)) * 100),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--size", default="224x168")
    parser.add_argument("--seed", type=int, default=5000011)
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--matcher", default="auto", choices=("auto", "xfeat", "sift"))
    parser.add_argument("--perturb", help="LO,HI,F: exact depth with cameras rotated LO..HI deg, focal x F")
    parser.add_argument(
        "--generator",
        default="pano3d-synth-1",
        help="scene generator version (docs/refine.md: pano3d-synth-1)",
    )
    parser.add_argument("-o", "--output", help="JSON report")
    args = parser.parse_args()
    import pano3d

    model = None
    if not args.perturb:
        from pano3d.inference.loading import load_model

        model = load_model(args.model)
    rows = []
    for index in range(args.scenes):
        scene = generate_scene(
            scene_seed(args.seed, index),
            frames=args.frames,
            size=parse_size(args.size),
            version=args.generator,
        )
        start = time.perf_counter()
        if args.perturb:
            from support.refine_support import perturbed_cameras, scene_prediction

            lo, hi, factor = (float(v) for v in args.perturb.split(","))
            K, poses = perturbed_cameras(scene, (lo, hi), factor, seed=index)
            prediction = scene_prediction(scene, K, poses)
        else:
            prediction = pano3d.predict(model, list(scene.images))
        predict_seconds = time.perf_counter() - start
        refined, report = refine_prediction(prediction, RefineOptions(matcher=args.matcher))
        row = {
            "scene": scene.name,
            "predict_s": predict_seconds,
            "model": camera_numbers(prediction, scene),
            "refined": camera_numbers(refined, scene),
            "report": report.to_dict(),
        }
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("scene", "model", "refined")}), flush=True)
        print(report.summary(), flush=True)
    summary = {
        side: {key: float(np.mean([r[side][key] for r in rows])) for key in rows[0][side]}
        for side in ("model", "refined")
    }
    summary["refined_scenes"] = sum(r["report"]["status"] == "refined" for r in rows)
    summary["refine_s_mean"] = float(np.mean([r["report"]["seconds"] for r in rows]))
    summary["predict_s_mean"] = float(np.mean([r["predict_s"] for r in rows]))
    print(json.dumps(summary, indent=1))
    if args.output:
        report = {"args": vars(args), "rows": rows, "summary": summary}
        Path(args.output).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
