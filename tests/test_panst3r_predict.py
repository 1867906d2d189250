"""End to end: convert the fixture checkpoint, `pano3d predict` / `--stream` / `query` on it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from pano3d.cli.main import main
from pano3d.data.synth.generate import generate_scene
from pano3d.inference.inputs import InputFrames
from pano3d.inference.loading import predict_panst3r
from pano3d.inference.predictor import PredictOptions
from pano3d.panst3r.io import load_panst3r
from pano3d.prediction import Prediction
from support.eval_support import eval_model_on_synth
from support.panst3r_support import CLASSES, FIXTURE, convert_fixture, dinov2_config_folder, rel_err, scene


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    pytest.importorskip("transformers")
    pytest.importorskip("sentencepiece")
    root = tmp_path_factory.mktemp("panst3r_e2e")
    convert_fixture(root)
    frames = generate_scene(11, frames=6, size=(96, 64))
    images = root / "images"
    images.mkdir()
    for i, image in enumerate(frames.images):
        Image.fromarray(image).save(images / f"frame_{i}.png")
    return root


def _predict(assets, out, *extra):
    argv = ["predict", str(assets / "images"), "-o", str(out), "--model", str(assets / "model"), "--quiet"]
    assert main([*argv, "--resolution", "96", "--keyframes", "4", *extra]) == 0


def test_predict_writes_and_rereads_every_output(assets, tmp_path):
    out = tmp_path / "out"
    _predict(assets, out)
    pred = Prediction.load(out)
    n, h, w = pred.confidence.shape
    assert (n, h, w) == (6, 64, 96) and pred.class_names == CLASSES
    assert any("PanSt3R: 4 keyframes" in note for note in pred.notes)
    kept = pred.confidence >= pred.min_confidence
    cloud = trimesh.load(out / "points.ply", process=False)
    assert len(cloud.vertices) == int(kept.sum())
    vertex = cloud.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(np.asarray(vertex["instance"]), pred.instance[kept])
    np.testing.assert_allclose(np.asarray(cloud.vertices), pred.points[kept], rtol=1e-6)
    segments = json.loads((out / "segments.json").read_text())["segments"]
    assert set(np.unique(pred.instance)) - {0} <= {s["id"] for s in segments}
    for i, name in enumerate(pred.frame_names):
        rgb = np.asarray(Image.open(out / "panoptic" / f"{name}.png").convert("RGB")).astype(np.int64)
        np.testing.assert_array_equal(rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2], pred.instance[i])
    assert (out / "colmap" / "sparse" / "0" / "images.txt").is_file()
    assert (out / "viewer.html").stat().st_size > 10_000
    assert pred.depth.shape == (n, h, w) and pred.query_mask_logits.shape[:2] == (16, 6)
    assert pred.text_encoder.startswith("panst3r:siglip:")
    # query: relevance from the SigLIP tower recorded in the folder
    assert main(["query", str(out), "bed", "a wooden floor"]) == 0
    relevance = (
        np.load(out / "query" / "relevance.npy") if (out / "query" / "relevance.npy").exists() else None
    )
    relevance = np.load(out / "query" / "relevance.npz")["relevance"].astype(np.float32)
    assert relevance.shape == (2, n, h, w) and not np.allclose(relevance[0], relevance[1])
    if relevance is not None:
        assert not np.allclose(relevance[0], relevance[1])


def test_predict_stream(assets, tmp_path):
    out = tmp_path / "stream"
    _predict(assets, out, "--stream")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["num_frames"] == 6 and meta["class_names"] == CLASSES
    assert len(list((out / "frames").iterdir())) == 6
    frame = np.load(out / "frames" / "frame_0.npz")
    assert frame["points"].shape == (*meta["size"], 3)


def test_api_predict_reproduces_official_masks_and_qubo_segments(assets):
    """On the fixture frames (already 64x96: no resize) the predict path gives the official masks;
    QUBO gives segments whose ids are the same in every frame."""
    model = load_panst3r(assets / "model")
    images = [((scene("land6")["inputs"][f"img/{i}"] + 1) * 127.5).round().byte().permute(1, 2, 0).numpy()
              for i in range(6)]  # fmt: skip
    frames = InputFrames(images, [f"v{i}" for i in range(6)], [])
    pred = predict_panst3r(
        model, frames, PredictOptions(keyframes=4, resolution=96), method="qubo", seed=1004
    )
    official = scene("land6")["outputs"]
    for i in range(6):
        mask = torch.from_numpy(pred.query_mask_logits[:, i].astype(np.float32))
        assert rel_err(mask, official[f"pred_masks/{i}"][0]) < 1e-2  # stored in float16
    assert pred.segments and all(s.query_indices for s in pred.segments)
    ids = {s.id for s in pred.segments}
    assert set(np.unique(pred.instance)) - {0} == ids
    for s in pred.segments:
        assert (pred.semantic[pred.instance == s.id] == s.class_id).all()
    # query data: scale * cos(query, class text) is the class logit, and the no-object logit is 0, so
    # a single text's relevance weight softmax([logit, 0])[0] is PanSt3R's sigmoid class score
    cos = pred.query_embeddings @ model.class_embeddings.numpy().T
    np.testing.assert_allclose(pred.logit_scale * cos, pred.query_class_logits[:, :-1], rtol=1e-4, atol=1e-4)
    assert (pred.query_class_logits[:, -1] == 0).all()


def test_predict_refuses_a_folder_without_classes(tmp_path, capsys):
    assert main(["convert", "panst3r", str(FIXTURE / "checkpoint.pth"), str(tmp_path / "m"),
                 "--dinov2", str(dinov2_config_folder(tmp_path))]) == 0  # fmt: skip
    frames = tmp_path / "f"
    frames.mkdir()
    Image.fromarray(np.zeros((64, 96, 3), np.uint8)).save(frames / "a.png")
    argv = ["predict", str(frames), "-o", str(tmp_path / "o"), "--model", str(tmp_path / "m"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no class embeddings" in err and err.count("\n") == 1


def test_eval_runs_the_converted_folder(assets, tmp_path):
    """`pano3d eval --model` on a PanSt3R folder: every protocol, on the folder's own predictions."""
    _, data = eval_model_on_synth(assets / "model", tmp_path, "96x64")
    from pano3d.eval.run import predict_for_eval

    arrays = predict_for_eval(str(assets / "model"), data / "scene_0000")
    assert arrays["points"].shape[0] == 4 and arrays["instance"].shape == arrays["semantic"].shape


def test_prediction_drops_non_finite_and_far_points_like_pano3d(assets, monkeypatch):
    """Issue 28: only Pano3D's path cleaned its geometry; a PanSt3R prediction kept NaN and far points."""
    from pano3d.inference.panst3r import PanSt3RRunner

    geometry = PanSt3RRunner._geometry

    def broken(self, raws):
        out = geometry(self, raws)
        out["points"][0, 3, 5] = float("nan")  # a non-finite pixel of frame 0
        out["points"][0, 7, 9] = 1e6  # a point absurdly far from the scene
        return out

    monkeypatch.setattr(PanSt3RRunner, "_geometry", broken)
    model = load_panst3r(assets / "model")
    images = list(generate_scene(11, frames=6, size=(96, 64)).images)
    pred = predict_panst3r(model, images, PredictOptions(keyframes=4, resolution=96))
    assert pred.confidence[0, 3, 5] == 0 and (pred.points[0, 3, 5] == 0).all()
    assert pred.confidence[0, 7, 9] == 0 and pred.points[0, 7, 9, 0] == 1e6  # kept, never exported
    assert not pred.kept()[0, 3, 5] and not pred.kept()[0, 7, 9]
    assert any("1 pixel(s) had a non-finite" in n for n in pred.notes)
    assert any("scene radii" in n for n in pred.notes)


def test_stream_segments_equal_the_whole_sequence_segments(assets, tmp_path):
    """Issue 28: with --stream a PanSt3R folder switched to pano3d's post-processing (and other
    keyframes); now it runs its official post-processing pass by pass, with the same result."""
    # standard_v2 on scene 3 gives segments with the random fixture weights (v1 gives none)
    folder = tmp_path / "v2"
    shutil.copytree(assets / "model", folder)
    config = json.loads((folder / "config.json").read_text())
    config["config"]["postprocess"] = "standard_v2"
    (folder / "config.json").write_text(json.dumps(config))
    images = tmp_path / "images"
    images.mkdir()
    for i, image in enumerate(generate_scene(3, frames=6, size=(96, 64)).images):
        Image.fromarray(image).save(images / f"frame_{i}.png")
    whole, stream = tmp_path / "whole", tmp_path / "stream"
    argv = [
        "predict",
        str(images),
        "--model",
        str(folder),
        "--quiet",
        "--resolution",
        "96",
        "--keyframes",
        "4",
    ]
    assert main([*argv, "-o", str(whole)]) == 0
    assert main([*argv, "-o", str(stream), "--stream"]) == 0
    pred = Prediction.load(whole)
    meta = json.loads((stream / "meta.json").read_text())
    assert meta["keyframes"] == [0, 1, 3, 5]  # the official linspace (floor) keyframes
    assert pred.segments, "the fixture must give segments for this test to mean anything"
    for i, name in enumerate(pred.frame_names):
        frame = np.load(stream / "frames" / f"{name}.npz")
        np.testing.assert_array_equal(frame["instance"], pred.instance[i])
        np.testing.assert_array_equal(frame["semantic"], pred.semantic[i])
        np.testing.assert_array_equal(frame["points"], pred.points[i])
        np.testing.assert_array_equal(frame["confidence"], pred.confidence[i])
    streamed = {e["id"]: (e["class_id"], e["query_indices"]) for e in meta["instances"] if e["frames"]}
    assert streamed == {s.id: (s.class_id, s.query_indices) for s in pred.segments if s.point_count}
    segments = json.loads((stream / "segments.json").read_text())["segments"]
    assert {s["id"]: s["point_count"] for s in segments} == {
        s.id: s.point_count for s in pred.segments if s.point_count
    }
