import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.eval.panoptic_quality import scene_panoptic_quality

THINGS, STUFF = (2, 3), (0, 1)


def _scene(seed=0, frames=3, ignore_fraction=0.02):
    rng = np.random.default_rng(seed)
    semantic = np.zeros((frames, 20, 20), np.int64)
    instance = np.zeros_like(semantic)
    semantic[:, 15:] = 1  # floor (stuff)
    for k, (r, c, cls) in enumerate([(2, 2, 2), (2, 10, 2), (8, 5, 3)], start=1):
        semantic[:, r : r + 5, c : c + 5] = cls
        instance[:, r : r + 5, c : c + 5] = k
    semantic[rng.random(semantic.shape) < ignore_fraction] = -1  # ignored GT pixels
    return semantic, instance


def test_perfect_prediction():
    semantic, instance = _scene()
    result = scene_panoptic_quality(semantic, instance, semantic, instance, THINGS, STUFF)
    assert result.pq == result.sq == result.rq == 1.0
    assert set(result.per_class) == {0, 1, 2, 3}


def test_instance_ids_may_be_permuted_but_must_be_consistent_across_frames():
    semantic, instance = _scene()
    permuted = np.where(instance > 0, 10 - instance, 0)
    assert scene_panoptic_quality(semantic, instance, semantic, permuted, THINGS, STUFF).pq == 1.0
    # frame-inconsistent ids: instance 1 gets a new id in frame 2 -> its segment splits (IoU 2/3 and 1/3)
    broken = instance.copy()
    broken[2][broken[2] == 1] = 7
    result = scene_panoptic_quality(semantic, instance, semantic, broken, THINGS, STUFF)
    chair = result.per_class[2]
    assert chair["tp"] == 2 and chair["fp"] == 1 and chair["fn"] == 0
    assert result.pq < 1.0


def test_hand_computed_merge_of_two_instances():
    semantic, instance = _scene(frames=1, ignore_fraction=0.0)
    merged = np.where(np.isin(instance, [1, 2]), 1, instance)  # both chairs predicted as one segment
    result = scene_panoptic_quality(semantic, instance, semantic, merged, THINGS, STUFF)
    chair = result.per_class[2]
    # the merged segment has IoU 25 / 50 = 0.5 with each chair: not > 0.5 -> no match; 1 FP and 2 FN
    assert chair["tp"] == 0 and chair["fp"] == 1 and chair["fn"] == 2
    assert result.per_class[3]["pq"] == 1.0
    assert result.pq == pytest.approx(3 / 4)


def test_stuff_instance_ids_are_ignored_and_rare_classes_dropped():
    semantic, instance = _scene(frames=1)
    noisy_stuff = instance + (semantic == 1) * 5  # instance ids on stuff pixels do not matter
    assert scene_panoptic_quality(semantic, instance, semantic, noisy_stuff, THINGS, STUFF).pq == 1.0
    pred = semantic.copy()
    pred[0, 8:13, 5:10] = 0  # the class-3 object is missed...
    pred[0, 0, 0] = 3  # ...and predicted at one pixel only: below 0.5 % of the pixels in the prediction
    result = scene_panoptic_quality(semantic, instance, pred, instance, THINGS, STUFF)
    # panoptic-lifting quirk: a class rare in the prediction OR in the GT is dropped from the mean
    assert 3 not in result.per_class and 2 in result.per_class


def test_empty_prediction_and_empty_gt():
    semantic, instance = _scene(frames=1)
    void = np.full_like(semantic, -1)
    result = scene_panoptic_quality(semantic, instance, void, np.zeros_like(instance), THINGS, STUFF)
    assert result.pq == 0.0
    everything_ignored = scene_panoptic_quality(void, instance, semantic, instance, THINGS, STUFF)
    assert math.isnan(everything_ignored.pq)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1))
def test_property_bounds(seed):
    rng = np.random.default_rng(seed)
    semantic, instance = _scene(seed % 100)
    pred_sem = np.where(rng.random(semantic.shape) < 0.1, rng.integers(0, 4, semantic.shape), semantic)
    pred_ins = np.where(rng.random(semantic.shape) < 0.1, rng.integers(0, 4, semantic.shape), instance)
    result = scene_panoptic_quality(semantic, instance, pred_sem, pred_ins, THINGS, STUFF)
    for value in (result.pq, result.sq, result.rq):
        assert 0.0 <= value <= 1.0
    assert result.pq <= min(result.sq, result.rq) + 1e-12


def test_predicted_void_as_a_stuff_class_adds_a_false_positive_class():
    """panoptic-lifting's class 0 is stuff: a predicted void region is an FP segment and a class with PQ 0."""
    semantic, instance = _scene(ignore_fraction=0.0)
    pred = semantic.copy()
    pred[:, 15:17] = -1  # part of the floor predicted as "no class" (8 % of the pixels)
    ours = scene_panoptic_quality(semantic, instance, pred, instance, THINGS, STUFF)
    assert -1 not in ours.per_class
    reference = scene_panoptic_quality(
        semantic, instance, pred, instance, THINGS, STUFF, pred_void_as_stuff=True
    )
    assert reference.per_class[-1] == {"pq": 0.0, "sq": 0.0, "rq": 0.0, "tp": 0, "fp": 1, "fn": 0}
    # ours: predicted void leaves the floor's union, floor IoU 180 / 180; reference: 180 / 300, plus a class
    # with PQ 0 in the mean
    assert ours.pq == 1.0
    assert reference.per_class[1]["pq"] == pytest.approx(0.6)
    assert reference.pq == pytest.approx((3 + 0.6 + 0) / 5)
    with pytest.raises(ValueError, match="pred_void_label"):
        scene_panoptic_quality(semantic, instance, pred, instance, THINGS, STUFF, pred_void_as_stuff=True,
                               pred_void_label=0)  # fmt: skip


def test_float32_areas_round_each_segment_iou_to_float32():
    semantic, instance = _scene(seed=4)
    pred_instance = instance.copy()
    pred_instance[:, 2, 2:5] = 0  # thing 1 loses 9 of 75 pixels: IoU 66/75 (not a float32 number)
    pred_semantic = np.where((pred_instance == 0) & (instance == 1), 1, semantic)
    exact = scene_panoptic_quality(semantic, instance, pred_semantic, pred_instance, THINGS, STUFF)
    stock = scene_panoptic_quality(semantic, instance, pred_semantic, pred_instance, THINGS, STUFF,
                                   float32_areas=True)  # fmt: skip
    assert stock.per_class[2]["sq"] != exact.per_class[2]["sq"]
    assert abs(stock.pq - exact.pq) < 1e-6
    for c, values in exact.per_class.items():
        for key in ("tp", "fp", "fn"):
            assert stock.per_class[c][key] == values[key]
