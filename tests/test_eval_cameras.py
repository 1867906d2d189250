"""Camera protocol (`pano3d.eval.cameras`) on hand-built trajectories with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pano3d.eval.cameras import auc_percent, camera_metrics, camera_scene, pair_errors, trajectory_error


def trajectory(seed: int, frames: int = 8) -> np.ndarray:
    """c2w poses (F, 4, 4): random orientations, centres along a curved walk of a few metres."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = Rotation.random(frames, random_state=seed).as_matrix()
    t = np.linspace(0, 1, frames)
    walk = np.stack([3 * t, np.sin(3 * t), 0.3 * t**2], 1)
    poses[:, :3, 3] = walk + rng.normal(scale=0.05, size=(frames, 3))
    return poses


def similarity(poses: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """The same cameras in another world frame: x -> scale * R x + t (c2w composed on the left)."""
    rng = np.random.default_rng(seed)
    world = np.eye(4)
    world[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    world[:3, 3] = rng.normal(size=3)
    out = world @ poses
    out[:, :3, 3] = (world[:3, :3] @ (scale * poses[:, :3, 3]).T).T + world[:3, 3]
    return out


def metrics(gt, pred, **kwargs) -> dict:
    return camera_metrics([camera_scene(gt, pred, **kwargs)])


def test_same_cameras_in_another_similarity_frame_are_perfect():
    gt = trajectory(0)
    m = metrics(gt, similarity(gt, 0.37, 1))
    for key in ("rra_5", "rta_5", "rra_15", "rta_15", "auc_30"):
        assert m[key] == pytest.approx(100.0)
    assert m["ate_percent_of_extent"] < 1e-6 and m["pairs"] == 28
    assert m["rotation_error_median_deg"] < 1e-5 and m["translation_error_median_deg"] < 1e-4


def test_a_known_rotation_of_one_camera_gives_that_error_on_its_pairs():
    gt = trajectory(2)
    pred = gt.copy()
    turn = Rotation.from_rotvec(np.radians(10.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
    pred[3, :3, :3] = pred[3, :3, :3] @ turn
    rot, trans = pair_errors(gt, pred)
    i, j = np.triu_indices(8, k=1)
    involved = (i == 3) | (j == 3)
    np.testing.assert_allclose(rot[involved], 10.0, atol=1e-6)
    np.testing.assert_allclose(rot[~involved], 0.0, atol=1e-6)
    # centres unchanged: pairs (i, 3) see camera i from a rotated camera 3, so their direction turns
    assert np.all(trans[(j == 3)] > 1.0) and np.allclose(trans[~involved], 0.0, atol=1e-5)
    m = metrics(gt, pred)
    assert m["rra_5"] == pytest.approx(100.0 * (~involved).mean()) and m["rra_15"] == 100.0


def test_permuted_frames_are_not_perfect():
    gt = trajectory(3)
    pred = gt[np.random.default_rng(0).permutation(8)]
    m = metrics(gt, pred)
    assert m["rra_15"] < 50 and m["auc_30"] < 30 and m["ate_percent_of_extent"] > 10


def test_mirrored_trajectories_are_not_perfect():
    gt = trajectory(4)
    # plane mirror x -> -x of the whole scene: centres M c, orientations M R M (a proper rotation again)
    mirror = np.diag([-1.0, 1.0, 1.0])
    pred = gt.copy()
    pred[:, :3, :3] = mirror @ gt[:, :3, :3] @ mirror
    pred[:, :3, 3] = gt[:, :3, 3] @ mirror
    m = metrics(gt, pred)
    # a near-planar path's mirror image is nearly a rotation of it, so the centres alone (ATE) barely
    # tell; the orientations do
    assert m["rra_5"] < 60 and m["auc_30"] < 60 and m["ate_percent_of_extent"] > 1
    # point mirror c -> -c with the orientations kept: every direction reversed (180 degrees, not folded)
    flipped = gt.copy()
    flipped[:, :3, 3] *= -1
    rot, trans = pair_errors(gt, flipped)
    np.testing.assert_allclose(rot, 0.0, atol=1e-6)
    np.testing.assert_allclose(trans, 180.0, atol=1e-4)
    m = metrics(gt, flipped)
    assert m["rta_30"] == 0.0 and m["auc_30"] == 0.0


def test_auc_is_the_mean_over_integer_thresholds_of_the_larger_error():
    rot = np.array([0.5, 10.5, 2.0, 40.0])
    trans = np.array([0.2, 1.0, 20.5, 1.0])  # max: 0.5, 10.5, 20.5, 40
    expected = np.mean([100 * np.mean(np.maximum(rot, trans) < t) for t in range(1, 31)])
    # by hand: t = 1..10 -> 25 %, 11..20 -> 50 %, 21..30 -> 75 %
    assert expected == pytest.approx((10 * 25 + 10 * 50 + 10 * 75) / 30)
    assert auc_percent(rot, trans) == pytest.approx(expected)


def test_ate_is_relative_to_the_trajectory_extent():
    gt = np.tile(np.eye(4), (4, 1, 1))
    gt[:, :3, 3] = [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]]  # a 2 m square: extent 2 * sqrt(2)
    pred = similarity(gt, 5.0, 7)
    out = trajectory_error(gt, pred)
    assert out["extent"] == pytest.approx(2 * np.sqrt(2)) and out["ate"] < 1e-9
    assert out["scale"] == pytest.approx(1 / 5.0)
    pred[0, :3, 3] += [0, 0, 0.4 * 5]  # one centre 0.4 m (in GT units) off the plane of the others
    assert 0 < metrics(gt, pred)["ate_percent_of_extent"] < 100 * 0.4 / (2 * np.sqrt(2))


def test_focal_error_is_relative_to_the_image_size():
    gt = trajectory(5, frames=3)
    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    gt_k, pred_k = np.repeat(k[None], 3, 0), np.repeat(k[None], 3, 0)
    pred_k[:, :2, :2] *= 2 * 1.1  # twice the resolution, 10 % longer focal
    m = metrics(gt, gt, gt_k=gt_k, gt_size=(48, 64), pred_k=pred_k, pred_size=(96, 128))
    assert m["focal_error_percent"] == pytest.approx(10.0)


def test_a_prediction_without_motion_and_frames_without_gt_pose():
    gt = trajectory(6, frames=5)
    still = gt.copy()
    still[:, :3, 3] = 0.0  # every camera at one place: no translation direction
    m = metrics(gt, still)
    assert m["rta_30"] == 0.0 and m["translation_error_median_deg"] == 90.0
    lost = gt.copy()
    lost[2] = -np.inf  # ScanNet's lost tracking: the frame leaves every pair
    stats = camera_scene(lost, similarity(gt, 2.0, 3))
    assert stats["frames"] == 4 and len(stats["rotation_error_deg"]) == 6
    assert camera_metrics([stats])["rra_5"] == pytest.approx(100.0)


def test_scenes_average_and_shapes_are_checked():
    a, b = trajectory(8), trajectory(9)
    perfect = camera_scene(a, a)
    bad = camera_scene(b, b[::-1])
    mean = camera_metrics([perfect, bad])
    assert mean["rra_15"] == pytest.approx((100 + camera_metrics([bad])["rra_15"]) / 2)
    assert mean["pairs"] == 56 and "degrees" in mean["units"]["*_deg"]
    with pytest.raises(ValueError, match="predicted camera poses"):
        camera_scene(a, a[:4])
