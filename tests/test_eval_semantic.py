import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.semantic import (
    SCANNET20_CLASS_IDS,
    SCANNET20_CLASS_NAMES,
    confusion_matrix,
    evaluate_labels,
    labels_to_index,
    semantic_metrics,
)

CASES = [f"case{i}" for i in range(1, 7)]


def _check(result, confusion, expected):
    big = np.array(expected["confusion_41x41_rows_gt_cols_pred"])
    ids = list(SCANNET20_CLASS_IDS)
    np.testing.assert_array_equal(big[np.ix_(ids, ids + [40])], confusion)
    assert big.sum() == confusion.sum()  # nothing outside the benchmark rows / columns
    assert result.miou == pytest.approx(expected["miou"], abs=1e-12)
    assert result.macc == pytest.approx(expected["macc"], abs=1e-12)
    for name, block in expected["classes"].items():
        i = SCANNET20_CLASS_NAMES.index(name)
        assert result.iou[i] == pytest.approx(block["iou"], abs=1e-12)
        assert (result.tp[i], result.fp[i], result.fn[i]) == (block["tp"], block["fp"], block["fn"])
        if block["acc"] is None:
            assert math.isnan(result.acc[i])
        else:
            assert result.acc[i] == pytest.approx(block["acc"], abs=1e-12)


@pytest.mark.parametrize("case", CASES)
def test_fixture_cases(fixtures_dir, case):
    folder = fixtures_dir / "scannet_eval" / "cases" / case
    data = np.load(folder / "inputs.npz")
    expected = json.loads((folder / "expected.json").read_text())["semantic"]
    confusion = confusion_matrix(data["sem_gt"], data["sem_pred"], SCANNET20_CLASS_IDS)
    _check(semantic_metrics(confusion, SCANNET20_CLASS_NAMES), confusion, expected)


def test_fixture_aggregate_sums_confusions(fixtures_dir):
    total = 0
    for case in CASES:
        data = np.load(fixtures_dir / "scannet_eval" / "cases" / case / "inputs.npz")
        total = total + confusion_matrix(data["sem_gt"], data["sem_pred"], SCANNET20_CLASS_IDS)
    expected = json.loads((fixtures_dir / "scannet_eval" / "aggregate" / "expected.json").read_text())[
        "semantic"
    ]
    _check(semantic_metrics(total, SCANNET20_CLASS_NAMES), total, expected)


def test_hand_computed_partial_case_with_ignore_and_unknown():
    gt = np.array([0, 0, 1, 1, 1, -1, 2])
    pred = np.array([0, 1, 1, 1, 7, 0, 0])  # 7 is not a class -> unknown column; -1 GT ignored
    result = evaluate_labels(gt, pred, (0, 1, 2), ("a", "b", "c"))
    # a: tp 1, fn 1, fp 1 (from c) -> 1/3; b: tp 2, fn 1 (unknown), fp 1 -> 2/4; c: tp 0, fn 1, fp 0 -> 0
    np.testing.assert_allclose(result.iou, [1 / 3, 2 / 4, 0.0])
    np.testing.assert_allclose(result.acc, [1 / 2, 2 / 3, 0.0])
    assert result.miou == pytest.approx((1 / 3 + 1 / 2) / 3)


def test_empty_gt_and_empty_prediction():
    result = evaluate_labels(np.full(5, -1), np.zeros(5), (0, 1), ("a", "b"))
    assert math.isnan(result.miou) and math.isnan(result.macc)
    result = evaluate_labels(np.array([0, 0, 1]), np.full(3, -1), (0, 1), ("a", "b"))
    assert result.miou == 0.0 and result.macc == 0.0
    # a class predicted but absent from GT has IoU 0 and no accuracy
    result = evaluate_labels(np.array([0, 0]), np.array([0, 1]), (0, 1), ("a", "b"))
    assert result.iou[1] == 0.0 and math.isnan(result.acc[1])
    assert result.macc == 0.5


def test_labels_to_index_unsorted_ids():
    np.testing.assert_array_equal(labels_to_index(np.array([39, 1, 5, 2]), (5, 39, 1)), [1, 2, 0, -1])
    np.testing.assert_array_equal(labels_to_index(np.array([1]), ()), [-1])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_property_bounds_perfect_and_counts(num_classes, seed):
    rng = np.random.default_rng(seed)
    ids = tuple(range(num_classes))
    names = tuple(str(i) for i in ids)
    gt = rng.integers(-1, num_classes, 300)
    pred = rng.integers(-1, num_classes + 1, 300)
    confusion = confusion_matrix(gt, pred, ids)
    assert confusion.sum() == (gt >= 0).sum()
    result = semantic_metrics(confusion, names)
    finite = result.iou[np.isfinite(result.iou)]
    assert np.all((finite >= 0) & (finite <= 1))
    with_gt = np.isfinite(result.acc)
    assert np.all(result.iou[with_gt] <= result.acc[with_gt] + 1e-12)  # IoU never exceeds recall
    perfect = semantic_metrics(confusion_matrix(gt, gt, ids), names)
    if (gt >= 0).any():
        assert perfect.miou == 1.0 and perfect.macc == 1.0
    # IoU is symmetric in (gt, pred) when both use only class labels
    both = np.clip(gt, 0, None), np.clip(pred, 0, num_classes - 1)
    forward = semantic_metrics(confusion_matrix(both[0], both[1], ids), names).iou
    backward = semantic_metrics(confusion_matrix(both[1], both[0], ids), names).iou
    np.testing.assert_allclose(forward, backward)


def test_panoptic_lifting_folder_miou_drops_rare_classes_and_unpredicted_pixels():
    from pano3d.eval.semantic import folder_miou_panoptic_lifting

    gt = np.array([1] * 500 + [2] * 498 + [3] * 2)
    pred = gt.copy()
    pred[:100] = -1  # no prediction: dropped by the folder code, FN for ours
    pred[500:502] = 3  # two class-2 pixels predicted as class 3 (rare in GT and prediction: 4 / 900)
    miou, iou = folder_miou_panoptic_lifting(gt, pred, (1, 2, 3))
    assert np.isnan(iou[2]) and iou[0] == 1.0 and iou[1] == pytest.approx(496 / 498)
    assert miou == pytest.approx((1.0 + 496 / 498) / 2)
    ours = evaluate_labels(gt, pred, (1, 2, 3), ("a", "b", "c"))
    assert ours.iou[0] == pytest.approx(400 / 500) and ours.iou[2] == pytest.approx(2 / 4)
