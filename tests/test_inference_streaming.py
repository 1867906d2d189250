"""Streaming (flat-memory) online prediction on the tiny random model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from pano3d.data.io import read_ply
from pano3d.errors import UserError
from pano3d.export.stream_outputs import ply_stream_header
from pano3d.inference.options import PredictOptions, StreamOptions
from pano3d.inference.postprocess import PostprocessConfig
from pano3d.inference.streaming import FrameFiles, predict_stream_to_folder
from pano3d.model import Pano3D
from pano3d.model.config import pano3d_preset

NUM_FRAMES = 40


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Pano3D(pano3d_preset("tiny")).eval()


def _frames(n: int, size: int = 64):
    rng = np.random.default_rng(0)
    for i in range(n):
        yield f"f{i:03d}", rng.integers(0, 256, (size, size, 3), dtype=np.uint8)


# the tiny model's random queries rarely pass the default object threshold: keep every query
LOOSE = PostprocessConfig(object_threshold=0.0, overlap_threshold=0.0, min_confidence=0.0)


def StreamingOptions(keyframes=20, chunk=8, postprocess=None, **kwargs) -> StreamOptions:  # noqa: N802
    predict = PredictOptions(keyframes=keyframes, render_chunk=chunk, progress=False, precision="fp32")
    if postprocess is not None:
        predict.postprocess = postprocess
    return StreamOptions(predict=predict, **kwargs)


def stream_predict(model, frames, out, options=None, keyframe_frames=None):
    return predict_stream_to_folder(model, frames, out, options, keyframe_frames).meta


def test_stream_writes_every_frame_and_a_patched_ply(model, tmp_path):
    frames = list(_frames(NUM_FRAMES))
    out = tmp_path / "out"
    options = StreamingOptions(keyframes=5, chunk=8, postprocess=LOOSE)
    summary = stream_predict(model, frames, out, options)
    assert summary.num_frames == NUM_FRAMES and summary.keyframes == [0, 10, 20, 29, 39]
    assert sorted(p.stem for p in (out / "frames").glob("*.npz")) == [n for n, _ in frames]
    record = np.load(out / "frames" / "f007.npz")
    h, w = summary.size
    assert record["points"].shape == (h, w, 3) and record["confidence"].shape == (h, w)
    assert record["semantic"].dtype == np.int32 and record["instance"].shape == (h, w)
    assert record["camera_pose"].shape == (4, 4) and record["intrinsics"].shape == (3, 3)
    np.testing.assert_array_equal(record["image"], frames[7][1])
    # every point passes min_confidence 0: the PLY holds all pixels, in stream order
    assert summary.num_points == NUM_FRAMES * h * w
    vertices, _ = read_ply(out / "points.ply")
    assert len(vertices["x"]) == summary.num_points
    np.testing.assert_array_equal(
        vertices["x"][: h * w], np.load(out / "frames" / "f000.npz")["points"][..., 0].ravel()
    )
    cloud = trimesh.load(out / "points.ply")
    assert len(cloud.vertices) == summary.num_points
    meta = json.loads((out / "meta.json").read_text())
    assert meta["num_frames"] == NUM_FRAMES and len(meta["rss_mb_after_chunk"]) == 5
    assert not list(tmp_path.glob(".out.*"))  # the temporary folder was renamed away


def test_instance_ids_are_query_ids_consistent_across_chunks(model, tmp_path):
    frames = list(_frames(16))
    a = predict_stream_to_folder(
        model, frames, tmp_path / "a", StreamingOptions(keyframes=4, chunk=4, postprocess=LOOSE)
    )
    b = predict_stream_to_folder(
        model, frames, tmp_path / "b", StreamingOptions(keyframes=4, chunk=16, postprocess=LOOSE)
    )
    num_queries = model.config.head.num_queries
    num_classes = model.config.head.num_classes
    for name, _ in frames:
        ra, rb = np.load(a.out_dir / "frames" / f"{name}.npz"), np.load(b.out_dir / "frames" / f"{name}.npz")
        np.testing.assert_allclose(ra["points"], rb["points"], rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(ra["semantic"], rb["semantic"])
        assert ra["instance"].max() <= num_queries + num_classes
    meta = json.loads((a.out_dir / "meta.json").read_text())
    for entry in meta["instances"]:
        if entry["is_thing"]:
            assert 1 <= entry["id"] <= num_queries
        else:
            assert entry["id"] == num_queries + 1 + entry["class_id"]


def test_plain_iterator_needs_keyframes_and_accepts_them(model, tmp_path):
    with pytest.raises(UserError, match="keyframe_frames"):
        stream_predict(model, _frames(6), tmp_path / "x")
    keys = [img for _, img in list(_frames(6))[::2]]
    summary = stream_predict(
        model, _frames(6), tmp_path / "y", StreamingOptions(chunk=4), keyframe_frames=keys
    )
    assert summary.num_frames == 6 and summary.keyframes is None  # given as images


def test_lazy_files_and_atomic_replacement(model, tmp_path):
    paths = []
    for name, img in _frames(5, size=80):
        paths.append(tmp_path / f"{name}.png")
        Image.fromarray(img).save(paths[-1])
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(UserError, match="refusing to replace"):  # not an earlier output, as pano3d.save
        predict_stream_to_folder(model, FrameFiles(paths), out, StreamingOptions(keyframes=2, chunk=2))
    (out / "meta.json").write_text("{}")  # an earlier output holding a file of the user's
    with pytest.raises(UserError, match="--overwrite"):
        predict_stream_to_folder(model, FrameFiles(paths), out, StreamingOptions(keyframes=2, chunk=2))
    summary = stream_predict(
        model, FrameFiles(paths), out, StreamingOptions(keyframes=2, chunk=2, overwrite=True)
    )
    assert summary.size == [64, 64]  # the tiny model's 64 px working size
    assert not (out / "old.txt").exists() and len(list((out / "frames").glob("*.npz"))) == 5


def test_failure_leaves_no_partial_output(model, tmp_path):
    def broken():
        yield from _frames(3)
        raise RuntimeError("decoder died")

    keys = [img for _, img in _frames(2)]
    with pytest.raises(RuntimeError, match="decoder died"):
        stream_predict(model, broken(), tmp_path / "out", StreamingOptions(chunk=2), keyframe_frames=keys)
    assert not any(tmp_path.iterdir())


def test_header_count_is_fixed_width():
    assert len(ply_stream_header(0)) == len(ply_stream_header(123_456_789))


def test_stream_options_hold_the_predict_options():
    post = PostprocessConfig(min_confidence=2.0)
    predict = PredictOptions(keyframes=7, render_chunk=3, resolution=96, precision="fp32", postprocess=post)
    stream = StreamOptions(predict=predict, write_npz=False)
    assert stream.predict is predict and stream.write_npz is False


def _inject_bad_points(monkeypatch, module):
    """The first chunk of each run gets a NaN point (frame 0) and a point at 1e6 (frame 1)."""
    real = module.chunk_geometry
    calls = []

    def broken(raw):
        chunk = real(raw)
        if not calls:
            chunk.points[0, 3, 5] = np.nan
            chunk.points[1, 7, 9] = 1e6
        calls.append(1)
        return chunk

    monkeypatch.setattr(module, "chunk_geometry", broken)
    return calls


def test_stream_drops_non_finite_and_far_points_like_predict(model, tmp_path, monkeypatch):
    """Issue 28: only the whole-sequence path dropped non-finite and far points; now both do,
    with the same scene sphere, so the streamed frames equal the prediction's arrays."""
    from pano3d.inference import predictor, streaming
    from pano3d.inference.predictor import Predictor

    frames = list(_frames(10))
    options = StreamingOptions(keyframes=3, chunk=4)
    calls = _inject_bad_points(monkeypatch, predictor)
    whole = Predictor(model, options.predict).predict([image for _, image in frames], [n for n, _ in frames])
    calls = _inject_bad_points(monkeypatch, streaming)
    predict_stream_to_folder(model, frames, tmp_path / "s", options)
    assert len(calls) == 3  # 10 frames in chunks of 4
    for i, (name, _) in enumerate(frames):
        record = np.load(tmp_path / "s" / "frames" / f"{name}.npz")
        np.testing.assert_array_equal(record["confidence"], whole.confidence[i])
        np.testing.assert_array_equal(record["points"], whole.points[i])
        np.testing.assert_array_equal(record["depth"], whole.depth[i])
    assert whole.confidence[0, 3, 5] == 0 and whole.confidence[1, 7, 9] == 0
    meta = json.loads((tmp_path / "s" / "meta.json").read_text())
    dropped = [n for n in whole.notes if "non-finite" in n or "scene radii" in n]
    assert len(dropped) == 2 and all(n in meta["notes"] for n in dropped)
    kept = whole.kept()
    assert meta["num_points"] == int(kept.sum())


def test_interrupted_stream_leaves_the_previous_output(model, tmp_path, monkeypatch):
    """Issue 28: the exports edited the folder after its rename, so an interrupted --stream run
    left a half-written folder; now the whole folder appears under one rename."""
    from pano3d.export import stream_outputs

    out = tmp_path / "out"
    frames = list(_frames(6))
    predict_stream_to_folder(model, frames, out, StreamingOptions(keyframes=2, chunk=4))
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stream_outputs, "write_outputs", interrupted)  # the sample exports
    with pytest.raises(KeyboardInterrupt):
        predict_stream_to_folder(
            model, list(_frames(6, size=80)), out, StreamingOptions(keyframes=3, chunk=2)
        )
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary folder left


def test_stream_reports_what_predict_reports(model, tmp_path):
    """Issue 30 item 4: meta.json keyframes are frame numbers; predictions.npz keeps the resize and
    precision notes; the speed and peak memory cover the whole run."""
    frames = [(n, img[:, :48]) for n, img in _frames(12)]  # 48x64: resized to the working size
    options = StreamingOptions(keyframes=3, chunk=4)
    summary = predict_stream_to_folder(model, frames, tmp_path / "s", options)
    meta = json.loads((tmp_path / "s" / "meta.json").read_text())
    assert meta["keyframes"] == [0, 6, 11] and summary.meta.keyframes == [0, 6, 11]
    notes = [str(n) for n in np.load(tmp_path / "s" / "predictions.npz")["notes"]]
    assert any(n.startswith("resized whole (every pixel kept) 12 frame(s)") for n in notes)
    assert any(n.startswith("precision fp32") for n in notes)
    assert any(n.startswith("streamed 12 frames") for n in notes)
    assert meta["frames_per_second"] == pytest.approx(12 / meta["seconds"])
    assert meta["peak_rss_mb"] >= max(rss for _, rss in meta["rss_mb_after_chunk"])
