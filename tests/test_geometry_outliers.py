"""Robust extents of point clouds (pano3d.geometry.outliers)."""

from __future__ import annotations

import numpy as np

from pano3d.geometry.outliers import far_point_mask, robust_box, scene_sphere


def _room_with_strays(seed: int = 0):
    rng = np.random.default_rng(seed)
    room = rng.uniform([-2.0, -1.5, 1.0], [2.0, 1.5, 6.0], size=(20_000, 3))
    strays = rng.normal(size=(30, 3)) * 3000.0
    return np.concatenate([room, strays]), len(room)


def test_far_points_and_non_finite_ones_are_flagged_and_nothing_else():
    points, count = _room_with_strays()
    points[5] = np.nan
    mask = far_point_mask(points)
    assert mask[5] and mask[count:].all()
    assert mask[:count].sum() == 1


def test_framing_and_boxes_ignore_a_few_strays():
    points, count = _room_with_strays()
    centre, radius = scene_sphere(points)
    assert np.abs(centre - [0.0, 0.0, 3.5]).max() < 0.1
    assert 2.0 < radius < 4.0  # the room's, not the strays' (kilometres)
    lo, hi = robust_box(points)
    assert np.all(np.asarray(lo) > [-2.1, -1.6, 0.9]) and np.all(np.asarray(hi) < [2.1, 1.6, 6.1])
