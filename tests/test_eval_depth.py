import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.depth import depth_metrics, multi_view_depth_metrics, per_view_depth_metrics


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


def test_percentile_cut_is_over_the_whole_map_as_iggt():
    """IGGT's threshold_depth_map: nanpercentile of the whole map, invalid zeros (and negatives) included."""
    gt = np.concatenate([np.zeros(500), np.arange(1.0, 501.0)]).reshape(1, 20, 50)
    gt[0, 0, :3] = np.nan  # nanpercentile ignores NaN
    pred = np.random.default_rng(3).uniform(1, 500, gt.shape)
    manual = gt.copy()
    manual[manual > np.nanpercentile(gt, 99)] = 0.0  # 10 pixels go (1 % of 1000)
    assert (manual > 0).sum() == 490
    expected = per_view_depth_metrics(manual, pred)
    got = per_view_depth_metrics(gt, pred, gt_percentile_cut=99)
    assert got.abs_rel == expected.abs_rel and got.scales[0] == expected.scales[0]
    valid_only = per_view_depth_metrics(gt, pred, gt_percentile_cut=99, percentile_over="valid")
    assert valid_only.abs_rel != got.abs_rel  # the valid-pixel percentile cuts only ~5 pixels
    # a threshold <= 0 (mostly invalid map) cuts nothing, as IGGT
    sparse = np.zeros((1, 20, 50))
    sparse[0, 0, 0] = 2.0
    assert per_view_depth_metrics(sparse, np.ones_like(sparse), 99).abs_rel == pytest.approx(0.0)


def test_nan_prediction_follows_iggt_by_default_and_strict_on_request():
    gt = np.array([[[1.0, 2.0, 4.0, 8.0]]])
    pred = np.array([[[2.0, 4.0, np.nan, 16.0]]])
    iggt = per_view_depth_metrics(gt, pred)
    # IGGT: median(pred) is NaN -> scale 1; the NaN pixel adds 0 to AbsRel, is an outlier, skipped by delta
    assert iggt.scales[0] == 1.0
    assert iggt.abs_rel == pytest.approx(100.0 * 3 / 4)
    assert iggt.inlier_103 == 0.0 and iggt.delta_125 == 0.0
    strict = per_view_depth_metrics(gt, pred, nonfinite="strict")
    # strict: scale = median(gt) / median(finite pred) = 3 / 4; NaN -> 0 -> clipped to 0.1
    assert strict.scales[0] == pytest.approx(0.75)
    assert strict.abs_rel == pytest.approx(100.0 * (0.5 + 0.5 + 3.9 / 4 + 0.5) / 4)


def test_infinite_gt_is_valid_for_iggt_and_invalid_when_strict():
    gt = np.array([[[1.0, 1.0, np.inf]]])
    pred = np.ones_like(gt)
    iggt = per_view_depth_metrics(gt, pred)
    assert iggt.abs_rel == 0.0  # |1 - inf| / inf is NaN -> 0
    assert iggt.inlier_103 == pytest.approx(100.0 * 2 / 3) and iggt.delta_125 == 100.0
    strict = per_view_depth_metrics(gt, pred, nonfinite="strict")
    assert strict.abs_rel == 0.0 and strict.inlier_103 == 100.0
    with pytest.raises(ValueError, match="nonfinite"):
        per_view_depth_metrics(gt, pred, nonfinite="other")


def test_delta_125_hand_computed_and_empty_frame_scale_is_nan():
    gt = np.array([[[1.0, 1.0, 1.0, 1.0]], [[0.0, 0.0, 0.0, 0.0]]])
    pred = np.array([[[1.0, 1.0, 1.2, 2.0]], [[1.0, 1.0, 1.0, 1.0]]])  # median scale 1/1.1
    result = per_view_depth_metrics(gt, pred)
    ratios = np.maximum(pred[0, 0] / 1.1, 1.1 / pred[0, 0])
    assert result.per_frame_delta_125[0] == pytest.approx(100.0 * np.mean(ratios < 1.25))
    assert math.isnan(result.per_frame_delta_125[1]) and math.isnan(result.scales[1])
    assert result.delta_125 == result.per_frame_delta_125[0]


SHAPES = [((16, 20), (32, 40)), ((30, 41), (17, 23)), ((17, 23), (30, 41)), ((64, 48), (24, 18))]


@pytest.mark.parametrize("shapes", SHAPES)
def test_nearest_resize_equals_skimage_order_0(shapes):
    """IGGT resizes with skimage.transform.resize(order=0, anti_aliasing=False), which is
    scipy.ndimage.zoom(order=0, grid_mode=True) (skimage >= 0.19); ours equals it, up- and downsampling."""
    from scipy import ndimage

    from pano3d.geometry.arrays import nearest_resize as _resize_nearest

    (h, w), (out_h, out_w) = shapes
    pred = np.random.default_rng(h * w).random((h, w))
    reference = ndimage.zoom(pred, (out_h / h, out_w / w), order=0, mode="mirror", grid_mode=True)
    np.testing.assert_array_equal(_resize_nearest(pred, (out_h, out_w)), reference)


def test_infinite_prediction_scale_zero_as_iggt():
    gt = np.array([[[1.0, 2.0, 3.0]]])
    pred = np.array([[[1.0, np.inf, np.inf]]])
    iggt = per_view_depth_metrics(gt, pred)
    # median(pred) = inf -> ratio 0 is finite, so IGGT keeps it: p = (0, NaN, NaN) -> clipped 0.1, NaN
    assert iggt.scales[0] == 0.0 and iggt.abs_rel == pytest.approx(100.0 * 0.9 / 3)
    strict = per_view_depth_metrics(gt, pred, nonfinite="strict")
    # strict: scale 2 from the finite pixel; +inf is clipped to 100 m
    assert strict.scales[0] == 2.0
    assert strict.abs_rel == pytest.approx(100.0 * (1.0 + 98.0 / 2 + 97.0 / 3) / 3)


def test_the_two_public_functions_are_depth_metrics_with_a_scale():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1.0, 5.0, (3, 6, 7))
    pred = gt * rng.uniform(0.5, 2.0, (3, 1, 1)) + rng.normal(0, 0.05, gt.shape)
    for public, scale in ((per_view_depth_metrics, "per_view"), (multi_view_depth_metrics, "sequence")):
        a, b = public(gt, pred, 99, "valid"), depth_metrics(gt, pred, 99, "valid", scale=scale)
        np.testing.assert_array_equal(a.scales, b.scales)
        np.testing.assert_array_equal(a.per_frame_abs_rel, b.per_frame_abs_rel)
    assert np.unique(multi_view_depth_metrics(gt, pred).scales).size == 1
    with pytest.raises(ValueError, match="scale must be"):
        depth_metrics(gt, pred, scale="frame")
