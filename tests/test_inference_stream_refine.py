"""`predict --stream --refine` (`pano3d.inference.stream_refine`) on the tiny random model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pano3d.data.io import read_ply
from pano3d.errors import UserError
from pano3d.export.stream_outputs import StreamFrame, frame_path
from pano3d.inference import stream_refine
from pano3d.inference.options import PredictOptions, StreamOptions
from pano3d.inference.postprocess import PostprocessConfig
from pano3d.inference.stream_refine import KeyframeCorrections, correct_frame, refine_frame_numbers
from pano3d.inference.streaming import predict_stream_to_folder
from pano3d.model import Pano3D
from pano3d.model.config import pano3d_preset
from pano3d.prediction import Prediction, kept_points
from pano3d.refine import RefineReport
from pano3d.refine.relift import relift

pytest.importorskip("pycolmap")

NUM_FRAMES = 12
LOOSE = PostprocessConfig(object_threshold=0.0, overlap_threshold=0.0, min_confidence=0.0)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Pano3D(pano3d_preset("tiny")).eval()


def frames(n: int = NUM_FRAMES, size: int = 64):
    rng = np.random.default_rng(0)
    return [(f"f{i:03d}", rng.integers(0, 256, (size, size, 3), dtype=np.uint8)) for i in range(n)]


def options(refine: bool, keyframes: int = 4) -> StreamOptions:
    predict = PredictOptions(
        keyframes=keyframes,
        render_chunk=4,
        progress=False,
        precision="fp32",
        postprocess=LOOSE,
        refine=refine,
    )
    return StreamOptions(predict=predict)


def frame_files(out, names) -> list[StreamFrame]:
    return [StreamFrame.load(frame_path(out, name)) for name in names]


def rigid(seed: int) -> np.ndarray:
    G = np.eye(4)
    G[:3, :3] = Rotation.from_rotvec(np.random.default_rng(seed).normal(size=3) * 0.3).as_matrix()
    G[:3, 3] = [0.4, -0.2, 0.1]
    return G


def moved_by(G: np.ndarray):
    """A stand-in for `refine_prediction` that moves every keyframe's camera by the world motion G
    (depth and focal unchanged), re-lifting its points as the refinement does."""

    def fake(prediction: Prediction, options=None, originals=None):
        poses = np.einsum("ij,njk->nik", G, prediction.camera_poses.astype(np.float64))
        num = prediction.num_frames
        points, depth = relift(
            prediction.depth, prediction.points, poses, prediction.intrinsics, np.ones(num, bool),
            np.ones(num), np.zeros(num),
        )  # fmt: skip
        report = RefineReport(status="refined", frames=num, registered=num, matcher="sift", method="test")
        return replace(prediction, camera_poses=poses.astype(np.float32), points=points, depth=depth), report

    return fake


def ply_xyz(path) -> np.ndarray:
    vertices, _ = read_ply(path)
    return np.stack([vertices["x"], vertices["y"], vertices["z"]], -1).astype(np.float64)


def test_refined_frames_are_the_keyframes_capped():
    assert refine_frame_numbers([0, 10, 20, 39], 40) == [0, 10, 20, 39]
    assert refine_frame_numbers([0, 10, 20, 39], 40, cap=2) == [0, 39]
    assert refine_frame_numbers(None, 5) == [0, 1, 2, 3, 4]  # keyframes given as images: all, capped
    assert len(refine_frame_numbers(None, 1000, cap=24)) == 24


def test_a_frame_takes_its_nearest_keyframes_similarity():
    # keyframe 0 at the origin, refined: moved by G, depth x 2, focal x 1.1; frame 3's points are the
    # similarity's image: rotation and centre as G's about the keyframe camera, scaled by 2
    height, width = 6, 8
    K = np.array([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]])
    G = rigid(1)
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.2]
    depth = np.full((height, width), 3.0)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    cam = np.stack([(u - 3.5) / 10, (v - 2.5) / 10, np.ones_like(u)], -1) * depth[..., None]
    frame = StreamFrame(
        np.zeros((height, width, 3), np.uint8), (cam + pose[:3, 3]).astype(np.float32),
        np.ones((height, width), np.float32), depth.astype(np.float32), np.zeros((height, width), np.int32),
        np.zeros((height, width), np.int32), pose.astype(np.float32), K.astype(np.float32),
        np.zeros((1, 2, 2), np.float16),
    )  # fmt: skip
    corrections = KeyframeCorrections(
        numbers=np.array([0, 10]), model_poses=np.stack([np.eye(4), np.eye(4)]),
        refined_poses=np.stack([G, np.eye(4)]), depth_scale=np.array([2.0, 1.0]),
        depth_shift=np.zeros(2), focal_ratio=np.array([1.0, 1.0]), refined={},
    )  # fmt: skip
    out = correct_frame(frame, 3, corrections)  # nearer to keyframe 0 than to 10
    expected = (2.0 * (cam + pose[:3, 3])) @ G[:3, :3].T + G[:3, 3]
    np.testing.assert_allclose(out.points, expected, atol=1e-5)
    np.testing.assert_allclose(out.depth, 6.0, atol=1e-6)
    np.testing.assert_allclose(out.camera_pose[:3, :3], G[:3, :3], atol=1e-6)


def test_stream_refine_moves_every_frame_and_records_it(model, tmp_path, monkeypatch):
    G = rigid(2)
    monkeypatch.setattr(stream_refine, "refine_prediction", moved_by(G))
    plain = predict_stream_to_folder(model, frames(), tmp_path / "plain", options(False))
    refined = predict_stream_to_folder(model, frames(), tmp_path / "refined", options(True))
    names = plain.meta.frame_names
    assert refined.meta.refinement["status"] == "refined" and plain.meta.refinement is None
    refined_frames = frame_files(tmp_path / "refined", names)
    for a, b in zip(frame_files(tmp_path / "plain", names), refined_frames):
        # a global motion of the keyframes moves every frame by it, whichever keyframe is nearest;
        # the points are re-lifted from the frame's depth on the moved camera (pixel-aligned)
        pose = G @ a.camera_pose.astype(np.float64)
        np.testing.assert_allclose(b.camera_pose, pose, atol=1e-4)
        moved = b.camera_pose.astype(np.float64)[None]
        expected, _ = relift(
            a.depth[None],
            a.points[None],
            moved,
            b.intrinsics[None],
            np.ones(1, bool),
            np.ones(1),
            np.zeros(1),
        )
        scale = float(np.abs(expected).max())  # float32 rounding of poses at the random model's scale
        np.testing.assert_allclose(b.points, expected[0], rtol=1e-5, atol=1e-6 * scale)
        np.testing.assert_array_equal(b.depth, a.depth)
        np.testing.assert_array_equal(b.semantic, a.semantic)
        np.testing.assert_array_equal(b.instance, a.instance)
    sample = Prediction.load(tmp_path / "refined")
    assert sample.refinement["status"] == "refined"
    assert any(n.startswith("refine: ") for n in sample.notes)
    # the PLY is written from the moved frames
    kept = [
        f.points[kept_points(f.points, f.confidence, refined.meta.min_confidence)] for f in refined_frames
    ]
    np.testing.assert_allclose(ply_xyz(tmp_path / "refined" / "points.ply"), np.concatenate(kept), atol=1e-5)


def test_a_failing_refinement_keeps_the_unrefined_stream(model, tmp_path):
    # the tiny random model on noise: nothing to register; every frame file stays as streamed
    plain = predict_stream_to_folder(model, frames(), tmp_path / "plain", options(False))
    kept = predict_stream_to_folder(model, frames(), tmp_path / "kept", options(True))
    assert kept.meta.refinement["status"] == "kept" and kept.meta.refinement["reason"]
    assert any("kept the model's cameras" in n for n in kept.meta.notes)
    names = plain.meta.frame_names
    for a, b in zip(frame_files(tmp_path / "plain", names), frame_files(tmp_path / "kept", names)):
        np.testing.assert_array_equal(a.camera_pose, b.camera_pose)
        np.testing.assert_array_equal(a.points, b.points)


def test_one_keyframe_is_refused_before_any_work(model, tmp_path):
    with pytest.raises(UserError, match="at least two .raise --keyframes"):
        predict_stream_to_folder(model, frames(), tmp_path / "one", options(True, keyframes=1))
    assert not (tmp_path / "one").exists()


def test_cli_stream_refine_writes_the_folder_and_warns_when_kept(tmp_path, capsys, monkeypatch):
    from PIL import Image

    from pano3d.cli import predict as predict_cli
    from pano3d.cli.main import main

    monkeypatch.setattr(predict_cli, "load_model", lambda name, device: model_for_cli())
    for name, image in frames(6):
        Image.fromarray(image).save(tmp_path / f"{name}.png")
    code = main(["predict", str(tmp_path), "-o", str(tmp_path / "out"), "--stream", "--refine", "--quiet",
                 "--keyframes", "3", "--min-confidence", "0"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "warning: --refine kept the model's cameras" in captured.err
    assert (tmp_path / "out" / "points.ply").exists() and (tmp_path / "out" / "meta.json").exists()


def model_for_cli():
    torch.manual_seed(0)
    return Pano3D(pano3d_preset("tiny")).eval()


def test_stream_cameras_from_matches_move_every_frame_through_the_keyframes(model, tmp_path, monkeypatch):
    # `cameras="matches"` in a stream: the keyframes' cameras solved (here: moved by G, as a stand-in
    # for the solver), every frame file moved by its nearest keyframe's correction, the notes say so
    G = rigid(3)
    move = moved_by(G)

    def solved(prediction):
        out, _ = move(prediction)
        return replace(out, notes=[*prediction.notes, "cameras from matches: (stand-in)"])

    monkeypatch.setattr(stream_refine, "with_match_cameras", solved)
    plain = predict_stream_to_folder(model, frames(), tmp_path / "plain", options(False))
    matched_options = options(False)
    matched_options = replace(matched_options, predict=replace(matched_options.predict, cameras="matches"))
    matched = predict_stream_to_folder(model, frames(), tmp_path / "matched", matched_options)
    names = plain.meta.frame_names
    for a, b in zip(frame_files(tmp_path / "plain", names), frame_files(tmp_path / "matched", names)):
        np.testing.assert_allclose(b.camera_pose, G @ a.camera_pose.astype(np.float64), atol=1e-4)
        np.testing.assert_array_equal(b.semantic, a.semantic)
    assert "cameras from matches: (stand-in)" in matched.meta.notes
    assert any(n.startswith("cameras: the 12 streamed frames moved") for n in matched.meta.notes)
    # kept cameras (the solver explains the matches no better): nothing moves
    monkeypatch.setattr(stream_refine, "with_match_cameras", lambda p: replace(p, notes=[*p.notes, "kept"]))
    kept = predict_stream_to_folder(model, frames(), tmp_path / "kept", matched_options)
    for a, b in zip(frame_files(tmp_path / "plain", names), frame_files(tmp_path / "kept", names)):
        np.testing.assert_array_equal(b.camera_pose, a.camera_pose)
    assert "kept" in kept.meta.notes
