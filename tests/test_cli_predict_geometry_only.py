"""`pano3d predict` on a backbone-only folder (a converted official checkpoint) says plainly that it predicts
geometry only: no segments from its untrained head, and --classes is refused with one line."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from pano3d.cli.main import main
from pano3d.convert.must3r import convert_must3r
from support.train_support import REPO


def test_backbone_only_folder_predicts_geometry_only(tmp_path, capsys):
    folder = convert_must3r(REPO / "tests" / "fixtures" / "must3r" / "checkpoint.pth", tmp_path / "must3r")
    rng = np.random.default_rng(0)
    for i in range(2):
        Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(tmp_path / f"{i}.png")
    frames = [str(tmp_path / "0.png"), str(tmp_path / "1.png")]
    common = ["--model", str(folder), "--resolution", "64", "--quiet", "--no-glb", "--no-colmap"]
    capsys.readouterr()
    assert main(["predict", *frames, "-o", str(tmp_path / "refused"), *common, "--classes", "scannet20"]) == 2
    err = capsys.readouterr().err
    assert "predicts geometry only" in err and "--classes cannot apply" in err and "Traceback" not in err
    assert not (tmp_path / "refused").exists()
    assert main(["predict", *frames, "-o", str(tmp_path / "out"), *common, "--min-confidence", "0"]) == 0
    assert "predicts geometry only (no segments)" in capsys.readouterr().err
    segments = json.loads((tmp_path / "out" / "segments.json").read_text())
    assert segments["segments"] == []
    assert (tmp_path / "out" / "points.ply").is_file() or any((tmp_path / "out").glob("*.ply"))


def test_python_api_on_a_backbone_only_folder_keeps_no_segments(tmp_path):
    import pytest

    import pano3d
    from pano3d.errors import UserError
    from pano3d.inference.loading import load_model

    folder = convert_must3r(REPO / "tests" / "fixtures" / "must3r" / "checkpoint.pth", tmp_path / "must3r")
    model = load_model(folder, "cpu")
    images = list(np.random.default_rng(1).integers(0, 255, (2, 48, 64, 3), dtype=np.uint8))
    prediction = pano3d.predict(model, images, resolution=64, precision="fp32")
    assert prediction.segments == [] and not prediction.instance.any()
    with pytest.raises(UserError, match="geometry only"):
        pano3d.predict(model, images, resolution=64, precision="fp32", classes="scannet20")
