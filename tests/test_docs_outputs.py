"""docs/outputs.md quotes what the code writes and what benchmarks/docs_numbers.py measured."""

from __future__ import annotations

import json
import re
from pathlib import Path

from pano3d.model import Pano3D
from support.export_support import make_prediction

ROOT = Path(__file__).parents[1]
DOC = (ROOT / "docs" / "outputs.md").read_text()
RECORD = json.loads((ROOT / "benchmarks" / "results" / "docs_numbers.json").read_text())


def test_every_predictions_npz_key_is_documented():
    keys = set(make_prediction().to_npz_arrays()) | {"depth"}
    table = set(re.findall(r"^\| `([a-z_0-9]+)` \|", DOC, flags=re.M))
    assert keys <= table, f"undocumented predictions.npz keys: {sorted(keys - table)}"


def test_the_shipped_threshold_is_the_shipped_config_and_the_record():
    threshold = Pano3D.from_pretrained("pano3d-synth-small").config.min_confidence
    assert RECORD["model_min_confidence"] == threshold
    assert f"recommends {threshold:.3f}" in DOC and f"`min_confidence` {threshold:.8g}" in DOC


def test_the_house_figures_are_the_records():
    house = RECORD["house"]
    colmap = house["colmap"]
    width, height = house["size_wxh"]
    tx, ty, tz = house["first_pose_translation"]
    quoted = [
        f"{width}×{height}",
        f"keeps {house['kept_points']:,} of {house['all_points']:,} points",
        f"within {house['max_distance_from_median_point']:.2f} scene units",
        f"{colmap['observations']:,} observations of its {colmap['points']:,} points",
        f"mean track {colmap['mean_track_length']:.2f}",
        f"reprojection error of\n{colmap['mean_reprojection_error_px']:.2f} px",
        f"({tx:.3f}, {ty:.3f}, {tz:.3f})".replace("-", "−"),
        f"rotation {house['first_pose_rotation_deg']:.1f}°",
        f"radius about its median point is {house['radius_p95']:.2f}",
    ]
    text = " ".join(DOC.split())
    missing = [q for q in quoted if " ".join(q.split()) not in text]
    assert not missing, f"docs/outputs.md does not quote benchmarks/results/docs_numbers.json: {missing}"


def test_the_script_measures_a_folder_of_photos(tmp_path):
    """benchmarks/docs_numbers.py end to end on two small photos and a tiny random model."""
    import importlib.util

    import numpy as np
    import torch
    from PIL import Image

    from pano3d.model.config import pano3d_preset

    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny")).save_pretrained(tmp_path / "model")
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(photos / f"p{i}.png")
    spec = importlib.util.spec_from_file_location("docs_numbers", ROOT / "benchmarks" / "docs_numbers.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "record.json"
    argv = ["--house", str(photos), "--model", str(tmp_path / "model"), "--min-confidence", "1"]
    argv += ["-o", str(out)]
    assert script.main(argv) == 0
    house = json.loads(out.read_text())["house"]
    assert house["frames"] == 2 and house["colmap"]["points"] > 0 and house["colmap"]["observations"] > 0
    assert set(house) >= {"first_pose_translation", "max_distance_from_median_point", "precision_notes"}
