"""pano3d.recipes.real_photos: the stereo pair's scores, depth by eval's own median scaling."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pano3d.eval.depth import per_view_depth_metrics
from pano3d.geometry.arrays import nearest_resize
from pano3d.recipes.real_photos import FOCAL_PX, disparity_to_depth, stereo_scores


def _pair(depth: np.ndarray, baseline: np.ndarray, focal: float) -> SimpleNamespace:
    height, width = depth.shape
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[1, :3, 3] = baseline
    intrinsics = np.stack([np.diag([focal, focal, 1.0])] * 2)
    return SimpleNamespace(
        confidence=np.ones((2, height, width)), depth=np.stack([depth, depth]), intrinsics=intrinsics,
        camera_poses=poses,
    )  # fmt: skip


def test_a_scaled_copy_of_the_truth_scores_perfectly():
    rng = np.random.default_rng(0)
    disparity = rng.uniform(40, 200, size=(50, 74))
    disparity[:3] = np.inf  # invalid GT rows (Middlebury marks them inf)
    gt = disparity_to_depth(disparity)
    small = nearest_resize(np.where(gt > 0, gt, 1.0), (25, 37))  # the prediction's grid
    pred = _pair(0.37 * small, np.array([0.2, 0.0, 0.0]), FOCAL_PX / 4)
    scores = stereo_scores(pred, disparity, photo_width=148)  # 37 predicted columns = 148 / 4
    assert scores["left_view_depth_abs_rel_percent"] == pytest.approx(0.0, abs=1e-9)
    assert scores["left_view_depth_delta_1.25_percent"] == pytest.approx(100.0)
    assert scores["baseline_direction_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert scores["focal_px_at_photo_width"] == pytest.approx([FOCAL_PX, FOCAL_PX])


def test_depth_scores_are_evals_per_view_abs_rel():
    rng = np.random.default_rng(1)
    disparity = rng.uniform(40, 200, size=(24, 32))
    gt = disparity_to_depth(disparity)
    noisy = gt * rng.uniform(0.7, 1.4, size=gt.shape)
    pred = _pair(noisy, np.array([0.0, 0.1, 0.0]), 300.0)
    scores = stereo_scores(pred, disparity, photo_width=32)
    expected = per_view_depth_metrics(gt[None], noisy[None])
    assert scores["left_view_depth_abs_rel_percent"] == pytest.approx(expected.abs_rel, rel=1e-12)
    assert scores["left_view_depth_delta_1.25_percent"] == pytest.approx(expected.delta_125, rel=1e-12)
    assert scores["baseline_direction_error_deg"] == pytest.approx(90.0)
