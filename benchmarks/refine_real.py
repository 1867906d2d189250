"""`--refine` on real photos nobody here made (docs/refine.md): registration, reprojection error,
focal and baseline direction against ground truth where there is some.

    python benchmarks/refine_real.py motorcycle                      # scikit-image's Middlebury pair
    python benchmarks/refine_real.py FOLDER_OR_IMAGES... [--matcher sift] [-o OUT]

`motorcycle`: the Middlebury 2014 "Motorcycle" pair scikit-image ships (pip install scikit-image;
rectified, focal 994.978 px at 741 px wide, baseline along the left camera's +x axis). For other
inputs (e.g. the 8 frames of Pi3's example "house") there is no GT: registration and errors only.
With -o the refined prediction is written (`pano3d.save`) and its COLMAP model re-read by pycolmap.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

from pano3d.refine import RefineOptions, refine_prediction

FOCAL_PX, WIDTH_PX = 994.978, 741


def motorcycle_images() -> list[Path]:
    spec = importlib.util.find_spec("skimage")
    if spec is None:
        raise SystemExit("pip install scikit-image (its sample images are bundled)")
    data = Path(list(spec.submodule_search_locations)[0]) / "data"
    return [data / "motorcycle_left.png", data / "motorcycle_right.png"]


def stereo_numbers(prediction) -> dict[str, float]:
    """Focal error (%) of each view and the baseline direction error (degrees) of the pair."""
    width = prediction.images.shape[2]
    focal = prediction.intrinsics[:, 0, 0].astype(np.float64) * WIDTH_PX / width
    poses = prediction.camera_poses.astype(np.float64)
    right_in_left = poses[0, :3, :3].T @ (poses[1, :3, 3] - poses[0, :3, 3])
    cos = right_in_left[0] / max(np.linalg.norm(right_in_left), 1e-12)
    return {
        "focal_px_at_741": focal.round(1).tolist(),
        "focal_error_pct": (np.abs(focal / FOCAL_PX - 1) * 100).round(1).tolist(),
        "baseline_direction_error_deg": float(np.degrees(np.arccos(np.clip(cos, -1, 1)))),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="+")
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--matcher", default="auto", choices=("auto", "xfeat", "sift"))
    parser.add_argument("-o", "--output", help="write the refined outputs here")
    args = parser.parse_args()
    import pano3d
    from pano3d.inference.loading import load_model

    stereo = args.inputs == ["motorcycle"]
    inputs = [str(p) for p in motorcycle_images()] if stereo else args.inputs
    from pano3d.inference.inputs import collect_inputs

    model = load_model(args.model)
    frames = collect_inputs(inputs)
    start = time.perf_counter()
    prediction = pano3d.predict(model, frames)
    predict_seconds = time.perf_counter() - start
    refined, report = refine_prediction(prediction, RefineOptions(matcher=args.matcher), frames.images)
    result = {"predict_s": predict_seconds, "report": report.to_dict()}
    if stereo:
        result["model"], result["refined"] = stereo_numbers(prediction), stereo_numbers(refined)
    if args.output:
        import pycolmap

        folder = pano3d.save(refined, args.output)
        rec = pycolmap.Reconstruction(str(Path(folder) / "colmap" / "sparse" / "0"))
        result["colmap"] = {
            "images": rec.num_reg_images(),
            "points": rec.num_points3D(),
            "observations": rec.compute_num_observations(),
            "mean_reprojection_error": rec.compute_mean_reprojection_error(),
        }
    print(report.summary())
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
