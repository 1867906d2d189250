"""`pano3d eval --model M --refine`: predictions refined before scoring, the report says so.

A tiny random-weight model on a tiny procedural scene runs the whole path (its cameras are noise,
so the refinement keeps them and says why); a prediction file whose refinement succeeded
(a procedural scene's exact depth on perturbed cameras, `support.refine_support`) is scored on its
refined cameras with its refine record in the report.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pycolmap")

from pano3d.cli.main import main  # noqa: E402
from pano3d.data.synth.writer import write_scene  # noqa: E402
from pano3d.refine import RefineOptions, refine_prediction  # noqa: E402
from support.eval_support import tiny_model_and_scene  # noqa: E402
from support.refine_support import make_scene, perturbed_cameras, scene_prediction  # noqa: E402

REFINE_FIELDS = {"status", "reason", "matcher", "method", "frames", "registered", "unregistered", "pairs",
                 "matches", "inliers", "tracks", "error_before", "error_after", "seconds"}  # fmt: skip


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_refine")
    tiny_model_and_scene(root, frames=6, size="96x72")
    return root


def _eval(data, out, *source) -> dict:
    assert main(["eval", "--data", str(data), *source, "--protocol", "all", "-o", str(out), "--quiet"]) == 0
    return json.loads(out.read_text())


def test_eval_model_refine_records_each_scene_and_equals_predict_refine(tiny, tmp_path, capsys):
    data, model = tiny / "data", str(tiny / "model")
    report = _eval(data, tmp_path / "r.json", "--model", model, "--refine")
    assert report["run"]["prediction"]["refine"]["matcher"] == "sift"
    record = report["scenes"]["scene_0000"]["refine"]
    assert REFINE_FIELDS <= set(record) and record["frames"] == 6 and record["matcher"] == "sift"
    assert record["status"] in ("refined", "kept")
    assert (record["status"] == "kept") == bool(record["reason"])
    assert 0 <= record["registered"] <= 6 and record["seconds"] > 0
    summary = report["refine"]
    assert summary["scenes"] == 1 and summary["frames"] == 6 and summary["matchers"] == ["sift"]
    assert summary["refined"] == int(record["status"] == "refined")
    # the same model through `predict --refine`, then scored as files: the same record and metrics
    argv = ["predict", str(data / "scene_0000" / "color"), "-o", str(tmp_path / "pred" / "scene_0000")]
    assert main([*argv, "--model", model, "--precision", "fp32", "--refine", "--quiet", "--no-glb"]) == 0
    files = _eval(data, tmp_path / "f.json", "--pred", str(tmp_path / "pred"))
    again = files["scenes"]["scene_0000"]["refine"]
    assert {k: v for k, v in again.items() if k != "seconds"} == {
        k: v for k, v in record.items() if k != "seconds"
    }
    assert files["aggregate"]["cameras"] == report["aggregate"]["cameras"]
    plain = _eval(data, tmp_path / "p.json", "--model", model)
    assert "refine" not in plain and "refine" not in plain["scenes"]["scene_0000"]
    assert plain["run"]["prediction"]["refine"] is None


def test_refine_options_need_a_model(tiny, tmp_path, capsys):
    argv = ["eval", "--data", str(tiny / "data"), "--pred", str(tmp_path), "--quiet"]
    assert main([*argv, "--refine"]) == 2
    assert main([*argv, "--refine-matcher", "xfeat"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--refine apply to --model only" in err[0] and "--refine-matcher apply to --model only" in err[1]


def test_a_refined_prediction_file_is_scored_on_its_refined_cameras(tmp_path, capsys):
    scene = make_scene(3, frames=8, size=(224, 168))
    write_scene(scene, tmp_path / "data" / "scene_0000", mesh_max_edge=None)
    K, poses = perturbed_cameras(scene, (10.0, 30.0), 1.3, seed=3)
    perturbed = replace(scene_prediction(scene, K, poses), frame_names=[str(i) for i in range(8)])
    refined, record = refine_prediction(perturbed, RefineOptions(matcher="sift"))
    assert record.refined, record.reason
    for name, prediction in (("model", perturbed), ("refined", refined)):
        folder = tmp_path / name / "scene_0000"
        folder.mkdir(parents=True)
        np.savez(folder / "predictions.npz", **prediction.to_npz_arrays())
    source = ["eval", "--data", str(tmp_path / "data"), "--protocol", "cameras"]
    before = _eval_cameras(source, tmp_path / "model", tmp_path / "b.json")
    after = _eval_cameras(source, tmp_path / "refined", tmp_path / "a.json")
    assert "refine" not in before
    scene_record = after["scenes"]["scene_0000"]["refine"]
    assert scene_record["status"] == "refined" and scene_record["registered"] == record.registered
    assert scene_record["error_after"] < scene_record["error_before"]
    assert after["refine"]["registered"] == record.registered and after["refine"]["refined"] == 1
    b, a = before["aggregate"]["cameras"], after["aggregate"]["cameras"]
    assert b["rra_5"] < 20 and a["rra_5"] > b["rra_5"] + 20
    assert a["focal_error_percent"] < b["focal_error_percent"]
    assert main([*source, "--pred", str(tmp_path / "refined")]) == 0  # the table has the [refine] block
    table = capsys.readouterr().out
    assert "[refine]" in table and f"{record.registered}/8 frames registered" in table
    shard = _eval_cameras([*source, "--shard", "0/1"], tmp_path / "refined", tmp_path / "s.json")
    assert main(["eval", "--merge", str(tmp_path / "s.json"), "-o", str(tmp_path / "m.json"), "--quiet"]) == 0
    merged = json.loads((tmp_path / "m.json").read_text())
    assert merged["refine"] == shard["refine"] == after["refine"]
    assert merged["scenes"]["scene_0000"]["refine"] == scene_record


def _eval_cameras(source, pred, out) -> dict:
    assert main([*source, "--pred", str(pred), "-o", str(out), "--quiet"]) == 0
    return json.loads(out.read_text())
