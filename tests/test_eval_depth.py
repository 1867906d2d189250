import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.depth import multi_view_depth_metrics, per_view_depth_metrics


def test_scaled_prediction_is_perfect_per_view_but_not_multi_view():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 5.0, (3, 8, 10))
    pred = gt * np.array([2.0, 3.0, 0.5])[:, None, None]  # a different scale per frame
    per_view = per_view_depth_metrics(gt, pred)
    assert per_view.abs_rel == pytest.approx(0.0, abs=1e-9)
    assert per_view.inlier_103 == 100.0
    np.testing.assert_allclose(per_view.scales, [0.5, 1 / 3, 2.0])
    mvd = multi_view_depth_metrics(gt, pred)
    assert mvd.abs_rel > 10.0 and mvd.inlier_103 < 100.0
    one_scale = multi_view_depth_metrics(gt, gt * 4.0)
    assert one_scale.abs_rel == pytest.approx(0.0, abs=1e-9) and one_scale.inlier_103 == 100.0


def test_hand_computed_partial_frame():
    gt = np.array([[[1.0, 2.0, 4.0, 0.0]]])  # last pixel invalid
    pred = np.array([[[1.0, 2.0, 2.0, 9.0]]])  # median 2 vs 2 -> scale 1
    result = per_view_depth_metrics(gt, pred)
    assert result.scales[0] == 1.0
    assert result.abs_rel == pytest.approx(100.0 * (0 + 0 + 0.5) / 3)
    assert result.inlier_103 == pytest.approx(100.0 * 2 / 3)


def test_clipping_zero_prediction_and_empty_frames():
    gt = np.array([[[1.0, 1.0]], [[0.0, 0.0]]])
    pred = np.array([[[0.0, 1.0]], [[1.0, 1.0]]])
    result = per_view_depth_metrics(gt, pred)
    # frame 0: scale median(gt)/median(pred) = 2 -> pred (0, 2), clipped to (0.1, 2) -> (90 % + 100 %) / 2;
    # frame 1 has no valid pixel
    assert result.per_frame_abs_rel[0] == pytest.approx(95.0)
    assert math.isnan(result.per_frame_abs_rel[1])
    assert result.abs_rel == pytest.approx(95.0)  # NaN frames are skipped
    assert math.isnan(per_view_depth_metrics(np.zeros((1, 2, 2)), np.ones((1, 2, 2))).abs_rel)


def test_prediction_is_resized_to_gt_by_nearest_neighbour():
    gt = np.ones((1, 4, 4))
    gt[0, :2, :2] = 2.0
    pred = np.array([[[2.0, 1.0], [1.0, 1.0]]])
    result = per_view_depth_metrics(gt, pred)
    assert result.abs_rel == pytest.approx(0.0) and result.inlier_103 == 100.0


def test_percentile_cut_drops_far_gt():
    gt = np.array([[[1.0] * 99 + [50.0]]])
    pred = np.ones_like(gt)
    assert per_view_depth_metrics(gt, pred, gt_percentile_cut=99).inlier_103 == 100.0
    assert per_view_depth_metrics(gt, pred).inlier_103 < 100.0


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 100.0))
def test_property_bounds_and_scale_invariance(seed, scale):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0.2, 10.0, (2, 5, 6)) * (rng.random((2, 5, 6)) > 0.2)
    pred = rng.uniform(0.2, 10.0, (2, 5, 6))
    a = per_view_depth_metrics(gt, pred)
    b = per_view_depth_metrics(gt, pred * scale)
    assert 0.0 <= a.inlier_103 <= 100.0 and a.abs_rel >= 0.0
    # median scaling removes a global scale (clipping cannot act: scaled values stay within [0.2, 10])
    assert a.abs_rel == pytest.approx(b.abs_rel, rel=1e-6)
