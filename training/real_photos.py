"""A model on real photos nobody here made: scikit-image's sample images, with the stereo pair's GT.

    pip install scikit-image      # only for its bundled sample images; nothing is downloaded
    python training/real_photos.py [--model FOLDER [--min-confidence 1]] -o /tmp/real_photos [--resolution R]

1. `coffee.png` (CC0, Rachel Michetti): one photo through `pano3d predict`; its panoptic overlay is
   what docs/results.md shows.
2. `motorcycle_left.png` / `motorcycle_right.png`: the Middlebury 2014 "Motorcycle" pair that
   scikit-image ships down-sampled by 4 with its ground-truth disparity and calibration (focal
   994.978 px, baseline 193.001 mm, disparity offset 31.086 px: depth = f B / (d + offset)). Both
   views through `pano3d predict`; scored against the GT:
   - per-view depth AbsRel and delta < 1.25 after median scaling (valid GT pixels, GT resized to
     the prediction's grid);
   - the focal of each view (the predicted intrinsics, back at the photo's width) against 994.978;
   - the angle between the predicted relative camera translation and the true one (the rectified
     pair's baseline is along the left camera's +x axis).
Writes `real_photos.json` beside the predictions and prints it.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.inference.prediction import Prediction

FOCAL_PX, BASELINE_MM, DISPARITY_OFFSET_PX = 994.978, 193.001, 31.086


def sample_data_dir() -> Path:
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("scikit-image is not installed: pip install scikit-image (its sample images are bundled)")
    return Path(list(spec.submodule_search_locations)[0]) / "data"


def predict(images: list[Path], out: Path, args: argparse.Namespace) -> Prediction:
    frames = out.with_name(out.name + "_frames")
    shutil.rmtree(frames, ignore_errors=True)
    frames.mkdir(parents=True)
    for i, image in enumerate(images):
        shutil.copy(image, frames / f"{i:02d}_{image.name}")
    command = ["pano3d", "predict", str(frames), "-o", str(out), "--quiet"]
    for flag, value in (
        ("--model", args.model),
        ("--resolution", args.resolution),
        ("--min-confidence", args.min_confidence),
    ):
        if value is not None:
            command += [flag, str(value)]
    subprocess.run(command, check=True)
    return Prediction.load(out)


def median_scaled(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    valid = np.isfinite(gt) & (gt > 0) & np.isfinite(pred) & (pred > 0)
    p, g = pred[valid], gt[valid]
    p = p * np.median(g) / np.median(p)
    ratio = np.maximum(p / g, g / p)
    return float(np.mean(np.abs(p - g) / g)), float(np.mean(ratio < 1.25))


def stereo_scores(pred: Prediction, disparity: np.ndarray, photo_width: int) -> dict:
    height, width = pred.confidence.shape[1:]
    gt_depth = FOCAL_PX * BASELINE_MM / 1000.0 / (disparity + DISPARITY_OFFSET_PX)
    gt_depth[~np.isfinite(disparity)] = np.nan
    gt_small = np.asarray(Image.fromarray(gt_depth.astype(np.float32)).resize((width, height), Image.NEAREST))
    # the right view's GT is not shipped; only the left view (frame 0) is scored for depth
    abs_rel, delta = median_scaled(pred.depth[0], gt_small)  # the network's own-camera depth
    focal = [float(k[0, 0]) * photo_width / width for k in pred.intrinsics]
    left_to_right = np.linalg.inv(pred.camera_poses[0]) @ pred.camera_poses[1]
    t = left_to_right[:3, 3]
    angle = math.degrees(math.acos(float(np.clip(t[0] / max(np.linalg.norm(t), 1e-12), -1.0, 1.0))))
    return {
        "left_view_depth_abs_rel": abs_rel,
        "left_view_depth_delta_1.25": delta,
        "focal_px_at_photo_width": focal,
        "focal_px_true": FOCAL_PX,
        "baseline_direction_error_deg": angle,
        "prediction_size": [height, width],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    parser.add_argument("--resolution", type=int, default=None)
    parser.add_argument("--min-confidence", type=float, default=None, help="for a folder that names none")
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args()
    data = sample_data_dir()
    args.output.mkdir(parents=True, exist_ok=True)
    coffee = predict([data / "coffee.png"], args.output / "coffee", args)
    pair = [data / "motorcycle_left.png", data / "motorcycle_right.png"]
    motorcycle = predict(pair, args.output / "motorcycle", args)
    disparity = np.load(data / "motorcycle_disp.npz")["arr_0"].astype(np.float64)
    photo_width = Image.open(pair[0]).size[0]
    record = {
        "model": args.model or "pano3d-synth-small (shipped)",
        "coffee": {"segments": [(s.class_name, s.pixel_count) for s in coffee.segments]},
        "motorcycle": stereo_scores(motorcycle, disparity, photo_width),
    }
    (args.output / "real_photos.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
