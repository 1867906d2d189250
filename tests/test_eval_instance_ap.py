import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.instance_ap import (
    SCANNET_INSTANCE_CLASS_NAMES,
    InstanceEvalSpec,
    InstanceMatchStats,
    average_precision,
    evaluate_scenes,
    match_scene,
    official_overlaps,
    summarize,
    to_class_agnostic,
)

CASES = [f"case{i}" for i in range(1, 7)]


def _close(value, expected, tol=1e-9):
    if expected is None:
        return math.isnan(value)
    return abs(value - expected) <= tol


def _load_case(fixtures_dir, case):
    data = np.load(fixtures_dir / "scannet_eval" / "cases" / case / "inputs.npz")
    expected = json.loads((fixtures_dir / "scannet_eval" / "cases" / case / "expected.json").read_text())
    return data, expected


def _check_class_aware(result, expected):
    assert _close(result.ap, expected["all_ap"])
    assert _close(result.ap50, expected["all_ap_50"])
    assert _close(result.ap25, expected["all_ap_25"])
    assert set(expected["classes"]) == set(SCANNET_INSTANCE_CLASS_NAMES)
    for ci, name in enumerate(SCANNET_INSTANCE_CLASS_NAMES):
        block = expected["classes"][name]
        assert _close(result.per_class_ap[name], block["ap"]), name
        assert _close(result.per_class_ap50[name], block["ap50"]), name
        assert _close(result.per_class_ap25[name], block["ap25"]), name
        for oi, value in enumerate(block["ap_per_overlap"]):
            assert _close(result.ap_per_overlap[ci, oi], value), (name, oi)


def _check_agnostic(result, expected):
    assert _close(result.ap, expected["ap"])
    assert _close(result.ap50, expected["ap50"])
    assert _close(result.ap25, expected["ap25"])
    for oi, value in enumerate(expected["ap_per_overlap"]):
        assert _close(result.ap_per_overlap[0, oi], value)


def test_overlaps_are_the_official_ones(fixtures_dir):
    _, expected = _load_case(fixtures_dir, "case1")
    assert list(official_overlaps()) == expected["instance"]["overlaps"]


@pytest.mark.parametrize("case", CASES)
def test_fixture_case_class_aware_and_agnostic(fixtures_dir, case):
    data, expected = _load_case(fixtures_dir, case)
    scene = (data["gt_ids"], data["pred_masks"], data["pred_labels"], data["pred_confs"])
    _check_class_aware(evaluate_scenes([scene]), expected["instance"])
    _check_agnostic(evaluate_scenes([scene], class_agnostic=True), expected["instance_class_agnostic"])
    # the fixture's own relabelled files through the class-aware code give the same (its "cabinet" row)
    relabelled = evaluate_scenes(
        [(data["agn_gt_ids"], data["pred_masks"], data["agn_pred_labels"], data["pred_confs"])]
    )
    _check_agnostic(
        type("R", (), {"ap": relabelled.per_class_ap["cabinet"], "ap50": relabelled.per_class_ap50["cabinet"],
                       "ap25": relabelled.per_class_ap25["cabinet"],
                       "ap_per_overlap": relabelled.ap_per_overlap[:1]})(),
        expected["instance_class_agnostic"],
    )  # fmt: skip


def test_fixture_aggregate_pools_scenes(fixtures_dir):
    scenes = []
    for case in CASES:
        data, _ = _load_case(fixtures_dir, case)
        scenes.append((data["gt_ids"], data["pred_masks"], data["pred_labels"], data["pred_confs"]))
    expected = json.loads((fixtures_dir / "scannet_eval" / "aggregate" / "expected.json").read_text())
    _check_class_aware(evaluate_scenes(scenes), expected["instance"])
    _check_agnostic(evaluate_scenes(scenes, class_agnostic=True), expected["instance_class_agnostic"])


def test_merged_scene_stats_equal_single_pooled_run(fixtures_dir):
    spec = InstanceEvalSpec()
    parts = []
    for case in CASES:
        data, _ = _load_case(fixtures_dir, case)
        stats = match_scene(data["gt_ids"], data["pred_masks"], data["pred_labels"], data["pred_confs"], spec)
        parts.append(InstanceMatchStats.from_json(json.loads(json.dumps(stats.to_json()))))
    merged = summarize(InstanceMatchStats.merge(parts[::-1]), spec)
    direct = summarize(InstanceMatchStats.merge(parts), spec)
    np.testing.assert_array_equal(merged.ap_per_overlap, direct.ap_per_overlap)


def _blob_scene(num_vertices=1000, sizes=(150, 200, 120), label=3):
    gt = np.zeros(num_vertices, np.int64)
    start = 0
    for k, size in enumerate(sizes, start=1):
        gt[start : start + size] = label * 1000 + k
        start += size
    masks = np.stack([gt == label * 1000 + k for k in range(1, len(sizes) + 1)])
    return gt, masks


def test_perfect_prediction_gives_ap_one():
    gt, masks = _blob_scene()
    result = evaluate_scenes([(gt, masks, np.full(3, 3), np.array([0.9, 0.8, 0.7]))])
    for value in (result.ap, result.ap50, result.ap25, result.per_class_ap["cabinet"]):
        assert value == pytest.approx(1.0, abs=1e-12)
    assert math.isnan(result.per_class_ap["bed"])  # no GT of that class


def test_no_prediction_gives_zero_and_no_gt_gives_nan():
    gt, masks = _blob_scene()
    empty = evaluate_scenes([(gt, np.zeros((0, len(gt)), bool), np.zeros(0, np.int64), np.zeros(0))])
    assert empty.ap == 0.0 and empty.per_class_ap["cabinet"] == 0.0
    no_gt = evaluate_scenes([(np.zeros(len(gt), np.int64), masks, np.full(3, 3), np.ones(3))])
    assert math.isnan(no_gt.ap) and math.isnan(no_gt.per_class_ap["cabinet"])


def test_duplicate_is_a_false_positive_and_small_predictions_are_dropped():
    gt, masks = _blob_scene(sizes=(200,))
    duplicate = masks[0].copy()
    duplicate[200:260] = True  # IoU 200/260 > 0.5 with the same GT
    tiny = np.zeros(len(gt), bool)
    tiny[300:350] = True  # 50 vertices < 100: dropped, not a FP
    preds = np.stack([masks[0], duplicate, tiny])
    result = evaluate_scenes([(gt, preds, np.full(3, 3), np.array([0.9, 0.5, 0.99]))])
    # at 0.5: PR points (score>=0.5: tp 1, fp 1 -> P .5 R 1), (>=0.9: P 1 R 1), artificial (P 1, R 0)
    assert result.ap_per_overlap[0, 0] == pytest.approx(1.0)
    # with the duplicate scored higher the curve starts with a FP
    result = evaluate_scenes([(gt, preds[:2], np.full(2, 3), np.array([0.5, 0.9]))])
    assert result.ap_per_overlap[0, 0] == pytest.approx(1.0)  # duplicate pushed with min score


def test_prediction_on_void_is_ignored_not_false_positive():
    gt, masks = _blob_scene(sizes=(200,))
    gt[500:700] = 1 * 1000 + 1  # wall: void for instance evaluation
    on_wall = np.zeros(len(gt), bool)
    on_wall[500:700] = True
    result = evaluate_scenes([(gt, np.stack([masks[0], on_wall]), np.full(2, 3), np.array([0.5, 0.9]))])
    assert result.per_class_ap["cabinet"] == pytest.approx(1.0, abs=1e-12)
    free = np.zeros(len(gt), bool)
    free[800:1000] = True  # unannotated vertices are void as well
    gt_free = gt.copy()
    gt_free[800:1000] = (
        3 * 1000 + 9
    )  # now the same vertices are an eligible cabinet -> a FN and a FP elsewhere
    result = evaluate_scenes([(gt_free, np.stack([masks[0], on_wall]), np.full(2, 3), np.array([0.5, 0.9]))])
    assert result.per_class_ap["cabinet"] < 1.0


def test_average_precision_hand_computed_with_ties():
    # scores 0.9 (TP), 0.5 (TP), 0.5 (FP), plus one hard FN
    is_true = np.array([True, True, False])
    scores = np.array([0.9, 0.5, 0.5])
    # unique thresholds: 0.5 -> tp 2, fp 1, fn 1: P 2/3, R 2/3; 0.9 -> tp 1, fp 0, fn 2: P 1, R 1/3
    # artificial P 1, R 0; widths (R_{k-1} - R_{k+1}) / 2 with R_0 := R_1: 1/6, 1/3, 1/6
    expected = (2 / 3) * (1 / 6) + 1 * (1 / 3) + 1 * (1 / 6)
    assert average_precision(is_true, scores, 1) == pytest.approx(expected, abs=1e-15)
    assert average_precision(np.zeros(0, bool), np.zeros(0), 3) == 0.0


def test_class_agnostic_relabel_handles_many_instances():
    gt = np.arange(1, 2501, dtype=np.int64) % 1000 + 3000 * (np.arange(2500) % 2 + 1)  # many ids
    new_gt, labels, spec = to_class_agnostic(gt, np.array([5, 40]))
    assert spec.label_divisor >= 10000
    assert np.all(new_gt[gt // 1000 == 3] // spec.label_divisor == 1)
    assert np.all(new_gt[gt // 1000 == 6] // spec.label_divisor == 1)  # sofa (6) is an instance class too
    assert len(np.unique(new_gt)) == len(np.unique(gt))
    wall = to_class_agnostic(np.array([1001, 1001, 3001]), np.array([3]))[0]
    assert wall[0] == 0 and wall[2] > 0  # wall stays void
    assert list(labels) == [1, 1]


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(min_value=1, max_value=6), st.integers(min_value=0, max_value=2**31 - 1))
def test_property_random_instances_bounds_and_perfect(num_instances, seed):
    rng = np.random.default_rng(seed)
    num_vertices = 1500
    gt = np.zeros(num_vertices, np.int64)
    owner = rng.integers(0, num_instances + 1, num_vertices)
    classes = rng.choice([3, 4, 5], num_instances)
    for k in range(1, num_instances + 1):
        gt[owner == k] = classes[k - 1] * 1000 + k
    ids = [i for i in np.unique(gt) if i != 0]
    perfect = np.stack([gt == i for i in ids]) if ids else np.zeros((0, num_vertices), bool)
    labels = np.array([i // 1000 for i in ids], np.int64)
    scores = rng.random(len(ids))
    result = evaluate_scenes([(gt, perfect, labels, scores)])
    eligible = any((gt == i).sum() >= 100 for i in ids)
    if eligible:
        assert result.ap == pytest.approx(1.0, abs=1e-12)
    noisy = perfect ^ (rng.random(perfect.shape) < 0.2)
    result = evaluate_scenes([(gt, noisy, labels, scores)], class_agnostic=True)
    for value in (result.ap, result.ap50, result.ap25):
        assert math.isnan(value) or 0.0 <= value <= 1.0
