"""A model on real photos nobody here made: scikit-image's sample images, with the stereo pair's GT.

    pip install scikit-image      # only for its bundled sample images; nothing is downloaded
    python training/real_photos.py [--model FOLDER [--min-confidence 1]] -o /tmp/real_photos [--resolution R]

1. `coffee.png` (CC0, Rachel Michetti): one photo through `pano3d predict`; its panoptic overlay is
   what docs/results.md shows.
2. `motorcycle_left.png` / `motorcycle_right.png`: the Middlebury 2014 "Motorcycle" pair with its
   ground-truth disparity; both views through `pano3d predict`, scored by
   `pano3d.recipes.real_photos.stereo_scores` (depth with the IGGT protocol's median scaling,
   focal, baseline direction).
Writes `real_photos.json` beside the predictions and prints it.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.prediction import Prediction
from pano3d.recipes.real_photos import stereo_scores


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
    command = [sys.executable, "-m", "pano3d", "predict", str(frames), "-o", str(out), "--quiet"]
    for flag, value in (
        ("--model", args.model),
        ("--resolution", args.resolution),
        ("--min-confidence", args.min_confidence),
    ):
        if value is not None:
            command += [flag, str(value)]
    subprocess.run(command, check=True)
    return Prediction.load(out)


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
