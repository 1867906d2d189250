"""The embedded default model `pano3d-synth-small`: shipped, loadable by name, documented, and as
good on freshly generated held-out scenes as docs/results.md says (thresholds just under what these
three scenes measured, so a regression fails)."""

from __future__ import annotations

import json

import pytest

from pano3d.cli.main import main
from pano3d.model import Pano3D, available_model_names, read_provenance
from pano3d.model.io import weights_dir

NAME = "pano3d-synth-small"
HELD_OUT_SEED = 4_000_037  # scene_seed(4_000_037, i): never used in training or selection (docs/results.md)
HELD_OUT_SCENE = ["--frames", "16", "--size", "192x144"]
# measured on held-out scenes 0-2 (the ones generated here), generator pano3d-synth-2, eval in fp32:
# 2D mIoU 0.4083, mesh mIoU3D 0.2284, PQ 0.2587, class-agnostic AP25 0.2245 (AP50 0.0723), per-view
# AbsRel 25.92 %, confidence AUROC 0.596 (generator v1 with eval's old precision auto: 0.4198, 0.2355,
# 0.2728, 0.2504, 26.34 %, 0.615); the 20-scene numbers are in docs/results.md.
THRESHOLDS = {
    ("iggt", "miou2d"): 0.40,
    ("unite", "miou3d"): 0.22,
    ("pq", "pq"): 0.25,
}
MIN_AGNOSTIC_AP25 = 0.22
MIN_CONFIDENCE_AUROC = 0.58
MAX_ABS_REL_PERCENT = 28.0
# its cameras from matches (config "cameras": "matches"; session 13, the same 3 scenes): RRA@15 80.3 %,
# RRA@30 93.1 %, AUC@30 17.3, ATE 13.95 % of the extent (its global pointmaps alone: RRA@15 ~25 %)
MIN_CAMERAS = {"rra_15": 75.0, "rra_30": 88.0, "auc_30": 14.0}
MAX_ATE_PERCENT = 17.0


def test_shipped_folder_is_small_and_records_its_recipe():
    assert NAME in available_model_names()
    folder = weights_dir() / NAME
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors"]
    assert sum(p.stat().st_size for p in folder.iterdir()) <= 25 * 2**20
    record = read_provenance(NAME)
    assert any("synth_v2/phase_c_joint.yaml" in step for step in record["recipe"])
    assert "train" in record["data_seeds"] and record["commit"]
    assert record["confidence_fit"]["scenes"] == 64  # phase D: training/fit_confidence.py
    model = Pano3D.from_pretrained(NAME)
    assert model.default_resolution == 192 and model.config.backbone == "online"
    assert model.config.min_confidence > 1.0  # the confidence ranks points, so it filters some
    assert model.config.head.text_encoder == "minilm" and len(model.class_names) == 18
    assert model.config.cameras == "matches"  # its global head does not register views


@pytest.mark.slow
def test_metrics_on_fresh_held_out_scenes(tmp_path):
    data = tmp_path / "held_out"
    argv = ["synth", str(data), "--scenes", "3", *HELD_OUT_SCENE]
    assert main([*argv, "--seed", str(HELD_OUT_SEED), "--quiet"]) == 0
    report = tmp_path / "report.json"
    assert main(["eval", "--data", str(data), "--model", NAME, "-o", str(report), "--quiet"]) == 0
    aggregate = json.loads(report.read_text())["aggregate"]
    for (protocol, key), threshold in THRESHOLDS.items():
        assert aggregate[protocol][key] >= threshold, (protocol, key, aggregate[protocol][key])
    assert aggregate["unite"]["instance_agnostic"]["ap25"] >= MIN_AGNOSTIC_AP25
    assert aggregate["iggt"]["confidence"]["auroc"] >= MIN_CONFIDENCE_AUROC
    assert aggregate["iggt"]["depth_abs_rel"] <= MAX_ABS_REL_PERCENT
    cameras = aggregate["cameras"]
    for key, threshold in MIN_CAMERAS.items():
        assert cameras[key] >= threshold, (key, cameras[key])
    assert cameras["ate_percent_of_extent"] <= MAX_ATE_PERCENT, cameras["ate_percent_of_extent"]


@pytest.mark.slow
def test_demo_runs_on_the_default_model(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--frames", "8"]) == 0
    printed = capsys.readouterr().out
    assert "metrics on held-out scene demo_0000" in printed and "2D mIoU" in printed
    report = json.loads((out / "metrics.json").read_text())
    assert report["aggregate"]["iggt"]["miou2d"] > 0
    assert (out / "prediction" / "demo_0000" / "viewer.html").is_file()


@pytest.mark.slow
def test_no_far_points_and_every_point_at_its_own_depth(tmp_path):
    """Issue 15: the shipped head put pixel (2, 10) of every 16x16 patch kilometres away."""
    import numpy as np

    from pano3d.inference.inputs import collect_inputs
    from pano3d.inference.predictor import PredictOptions, Predictor

    data = tmp_path / "scene"
    argv = ["synth", str(data), "--scenes", "1", "--frames", "8", "--size", "192x144"]
    assert main([*argv, "--seed", str(HELD_OUT_SEED), "--quiet"]) == 0
    frames = collect_inputs(sorted(data.glob("*/color")))
    prediction = Predictor(Pano3D.from_pretrained(NAME), PredictOptions(progress=False)).predict(frames)
    kept = prediction.confidence > 0
    xyz = prediction.points[kept]
    assert kept.mean() > 0.99
    assert np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1).max() < 30.0  # a room, metres
    world_to_camera = np.linalg.inv(prediction.camera_poses.astype(np.float64))
    camera = np.einsum("nij,nhwj->nhwi", world_to_camera[:, :3, :3], prediction.points) + world_to_camera[
        :, None, None, :3, 3
    ]
    error = np.abs(camera[..., 2] - prediction.depth) / prediction.depth
    assert np.percentile(error[kept], 99.9) < 0.5
    for segment in prediction.segments:
        if segment.box_min is not None:
            assert np.all(np.subtract(segment.box_max, segment.box_min) < 30.0), segment
