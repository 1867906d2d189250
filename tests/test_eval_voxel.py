import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.voxel import VoxelCounts, voxel_counts, voxelize_labels


def _cloud(seed=0, n=2000):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, 1.0, (n, 3))
    labels = (points[:, 0] > 0.5).astype(np.int64) + 2 * (points[:, 1] > 0.7)
    return points, labels


def test_perfect_prediction():
    points, labels = _cloud()
    counts = voxel_counts(points, labels, points, labels, class_ids=(0, 1, 2, 3))
    assert counts.miou() == 1.0
    assert counts.fp.sum() == counts.fn.sum() == 0


def test_occupancy_and_class_must_both_agree():
    gt = np.array([[0.05, 0.05, 0.05], [0.15, 0.05, 0.05], [0.25, 0.05, 0.05]])
    gt_labels = np.array([0, 0, 1])
    # voxel 0 right, voxel 1 wrong class, voxel 2 missing, one extra voxel far away
    pred = np.array([[0.05, 0.05, 0.05], [0.15, 0.05, 0.05], [0.95, 0.95, 0.95]])
    pred_labels = np.array([0, 1, 1])
    counts = voxel_counts(gt, gt_labels, pred, pred_labels, class_ids=(0, 1))
    np.testing.assert_array_equal(counts.tp, [1, 0])
    np.testing.assert_array_equal(counts.fn, [1, 1])
    np.testing.assert_array_equal(counts.fp, [0, 2])
    np.testing.assert_allclose(counts.iou(), [0.5, 0.0])


def test_majority_vote_ignore_labels_and_filters():
    points = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.03, 0.03, 0.03], [0.5, 0.5, 0.5]])
    keys, classes = voxelize_labels(points[:3], np.array([1, 1, 0]), 0.1)
    assert keys.tolist() == [[0, 0, 0]] and classes.tolist() == [1]
    assert voxelize_labels(points[:2], np.array([2, 0]), 0.1)[1].tolist() == [0]  # tie -> smallest class
    assert len(voxelize_labels(points[:3], np.array([0, 1, 1]), 0.1, min_points=4)[0]) == 0
    gt_labels = np.array([1, 1, 1, -1])  # the last GT point is ignored
    confidence = np.array([1.0, 1.0, 1.0, 0.1])
    counts = voxel_counts(points, gt_labels, points, np.array([1, 1, 1, 0]), (0, 1), 0.1, confidence, 0.5)
    assert counts.miou() == 1.0  # the low-confidence point is dropped, so no FP for class 0
    dense = voxel_counts(
        points, gt_labels, points, np.array([1, 1, 1, 0]), (0, 1), 0.1, min_points_per_voxel=2
    )
    assert dense.fp.sum() == 0 and dense.tp[1] == 1


def test_empty_inputs():
    empty = np.zeros((0, 3))
    points, labels = _cloud()
    nothing = voxel_counts(points, labels, empty, np.zeros(0), (0, 1, 2, 3))
    assert nothing.miou() == 0.0 and nothing.tp.sum() == 0
    assert math.isnan(voxel_counts(empty, np.zeros(0), empty, np.zeros(0), (0, 1)).miou())


def test_counts_add_over_scenes():
    a = VoxelCounts(np.array([1, 0]), np.array([0, 1]), np.array([1, 1]))
    b = VoxelCounts(np.array([2, 1]), np.array([1, 0]), np.array([0, 0]))
    total = a + b
    np.testing.assert_array_equal(total.tp, [3, 1])
    assert total.miou() == pytest.approx((3 / 5 + 1 / 3) / 2)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1))
def test_property_bounds_and_symmetry(seed):
    rng = np.random.default_rng(seed)
    gt, gt_labels = _cloud(seed % 1000, 300)
    pred = gt + rng.normal(scale=0.05, size=gt.shape)
    pred_labels = np.where(rng.random(300) < 0.2, rng.integers(0, 4, 300), gt_labels)
    forward = voxel_counts(gt, gt_labels, pred, pred_labels, (0, 1, 2, 3))
    backward = voxel_counts(pred, pred_labels, gt, gt_labels, (0, 1, 2, 3))
    iou = forward.iou()
    assert np.all((iou[np.isfinite(iou)] >= 0) & (iou[np.isfinite(iou)] <= 1))
    np.testing.assert_array_equal(forward.tp, backward.tp)  # swapping roles swaps FP and FN only
    np.testing.assert_array_equal(forward.fp, backward.fn)
