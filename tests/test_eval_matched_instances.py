import numpy as np
import pytest

from pano3d.eval.matched_instances import matched_instances, per_frame_matched_instances


def test_hand_computed_assignment():
    gt = np.array([[1, 1, 1, 1, 2, 2, 0, 0]])
    # pred 5 covers gt 1 (IoU 3/4, acc 3/4); pred 7 overlaps gt 2 with IoU 1/3 (< 0.5: not a match)
    pred = np.array([[5, 5, 5, 0, 7, 0, 7, 7]])
    result = matched_instances(gt, pred)
    assert result.num_matches == 1
    assert result.miou == pytest.approx(0.75) and result.macc == pytest.approx(0.75)


def test_hungarian_is_one_to_one_and_ids_need_not_agree():
    gt = np.array([[1, 1, 2, 2]])
    pred = np.array([[9, 9, 9, 9]])  # one prediction for two GT: at most one match, IoU 0.5 >= 0.5
    result = matched_instances(gt, pred)
    assert result.num_matches == 1 and result.miou == 0.5 and result.macc == 1.0
    assert matched_instances(gt, np.array([[4, 4, 3, 3]])).miou == 1.0


def test_empty_inputs_score_zero_as_iggt():
    zeros = np.zeros((2, 3), np.int64)
    ones = np.ones((2, 3), np.int64)
    for gt, pred in ((zeros, ones), (ones, zeros), (zeros, zeros)):
        result = matched_instances(gt, pred)
        assert (result.miou, result.macc, result.num_matches) == (0.0, 0.0, 0)
    with pytest.raises(ValueError, match="shape"):
        matched_instances(zeros, np.zeros((3, 2)))


def test_scene_pooling_needs_consistent_ids_per_frame_does_not():
    gt = np.stack([np.array([[1, 1, 0, 0]]), np.array([[1, 1, 0, 0]])])
    pred = np.stack([np.array([[3, 3, 0, 0]]), np.array([[8, 8, 0, 0]])])  # renumbered in frame 1
    frames = per_frame_matched_instances(gt, pred)
    assert [f.miou for f in frames] == [1.0, 1.0]
    assert matched_instances(gt, pred).miou == 0.5
