import numpy as np
import pytest

import pano3d.prediction as pano3d_prediction
from pano3d.errors import UserError
from pano3d.export.writer import write_outputs
from pano3d.prediction import Prediction
from support.export_support import FRAMES, HEIGHT, WIDTH, make_prediction


def test_save_load_round_trip(tmp_path):
    pred = make_prediction()
    pred.depth = np.linspace(0.5, 4.0, pred.confidence.size, dtype=np.float32).reshape(pred.confidence.shape)
    write_outputs(pred, tmp_path / "out")
    loaded = Prediction.load(tmp_path / "out")
    for name in (
        "images",
        "points",
        "confidence",
        "camera_poses",
        "semantic",
        "instance",
        "query_mask_logits",
        "depth",
    ):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(pred, name))
    assert loaded.class_names == pred.class_names and loaded.frame_names == pred.frame_names
    assert [s.id for s in loaded.segments] == [1, 2, 3]
    assert loaded.segments[1].class_name == "chair" and loaded.segments[1].point_count > 0
    assert loaded.logit_scale == pytest.approx(10.0) and loaded.notes == ["synthetic"]
    with np.load(tmp_path / "out" / "predictions.npz", allow_pickle=False) as data:
        assert data["points"].shape == (FRAMES, HEIGHT, WIDTH, 3)


def test_load_errors_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        Prediction.load(tmp_path)
    (tmp_path / "predictions.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="cannot read"):
        Prediction.load(tmp_path)


def test_relevance_formula_and_text_dependence():
    pred = make_prediction()
    rng = np.random.default_rng(1)
    texts = rng.normal(size=(2, 8)).astype(np.float32)
    rel = pred.relevance(texts)
    assert rel.shape == (2, FRAMES, HEIGHT, WIDTH)
    assert not np.allclose(rel[0], rel[1])
    # the formula, by hand, at one pixel inside segment 2 (query 0's mask) of frame 0
    q = pred.query_embeddings / np.linalg.norm(pred.query_embeddings, axis=1, keepdims=True)
    t = texts / np.linalg.norm(texts, axis=1, keepdims=True)
    logits = np.concatenate([10.0 * q @ t.T, pred.query_class_logits[:, -1:]], axis=1)
    p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    sig = 1 / (
        1 + np.exp(-pred.query_mask_logits[:, 0, 2, 2].astype(np.float64))
    )  # cells around (10, 12) agree
    np.testing.assert_allclose(rel[:, 0, 10, 12], p[:, :2].T @ sig, rtol=1e-3)
    # a text aligned with query 0 is most relevant inside query 0's mask
    aligned = pred.relevance(pred.query_embeddings[:1] * 5)
    inside, outside = aligned[0][pred.instance == 2].mean(), aligned[0][pred.instance == 0].mean()
    assert inside > outside
    valid = pred.confidence > 2
    assert pred.point_relevance(texts, valid).shape == (2, int(valid.sum()))


def test_relevance_rejects_wrong_dimension():
    with pytest.raises(UserError, match="dimension"):
        make_prediction().relevance(np.ones((1, 5)))


def test_shape_validation():
    pred = make_prediction()
    with pytest.raises(ValueError, match="semantic"):
        Prediction(**{**pred.__dict__, "semantic": pred.semantic[:, :-1]})


def test_predictions_npz_is_read_by_the_evaluation_code(tmp_path):
    from pano3d.eval.dataset_io import read_prediction
    from pano3d.eval.scene import SceneGroundTruth

    pred = make_prediction()
    write_outputs(pred, tmp_path / "out")
    depth = np.einsum("nij,nhwj->nhwi", np.linalg.inv(pred.camera_poses)[:, :3, :3], pred.points)[..., 2]
    depth += np.linalg.inv(pred.camera_poses)[:, None, None, 2, 3]
    gt = SceneGroundTruth(
        name="scene",
        depth=depth,
        intrinsics=pred.intrinsics,
        poses=pred.camera_poses,
        semantic=pred.semantic,
        instance=pred.instance,
        class_ids=(0, 1, 2),
        class_names=tuple(pred.class_names),
        thing_ids=(1, 2),
        frame_names=tuple(f"frame_{i:03d}" for i in range(FRAMES)),
    )
    scene_pred, frames = read_prediction(tmp_path / "out" / "predictions.npz", gt)
    np.testing.assert_array_equal(frames, np.arange(FRAMES))
    np.testing.assert_array_equal(scene_pred.semantic, pred.semantic)
    np.testing.assert_array_equal(scene_pred.instance, pred.instance)
    np.testing.assert_allclose(scene_pred.depth, depth, rtol=1e-4)
    assert scene_pred.mask_probs.shape == pred.query_mask_logits.shape


def test_min_confidence_has_one_fallback_rule():
    assert pano3d_prediction.resolve_min_confidence(2.0, 1.0) == 2.0
    assert pano3d_prediction.resolve_min_confidence(None, 1.0) == 1.0
    assert pano3d_prediction.resolve_min_confidence(None, None) == pano3d_prediction.DEFAULT_MIN_CONFIDENCE
