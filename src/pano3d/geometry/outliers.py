"""Robust extents of a point cloud: far-point rejection, percentile boxes, a framing sphere.

A handful of stray points (any model makes some) must not decide a box or a view: extents here come
from percentiles around the median point, never from min / max.
"""

from __future__ import annotations

import numpy as np

FAR_FACTOR = 10.0  # a point is absurdly far beyond this many times the scene radius
SCENE_PERCENTILE = 95.0  # the scene radius: this percentile of the distances to the median point
BOX_PERCENTILES = (1.0, 99.0)  # per-axis percentiles of a segment's box
MAX_SAMPLE = 200_000  # distances are estimated on at most this many points (seeded subsample)


def scene_sample_index(count: int) -> np.ndarray | None:
    """Which of `count` points estimate the scene sphere: None = all of them, else MAX_SAMPLE
    indices (seeded), so a stream can gather the same sample frame by frame."""
    if count <= MAX_SAMPLE:
        return None
    return np.random.default_rng(0).choice(count, MAX_SAMPLE, replace=False)


def _sample(xyz: np.ndarray) -> np.ndarray:
    index = scene_sample_index(len(xyz))
    return xyz if index is None else xyz[index]


def scene_sphere(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """(P, 3) finite points -> (centre (3,) = median point, radius = 95th percentile distance)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if len(xyz) == 0:
        return np.zeros(3), 1.0
    sample = _sample(xyz)
    centre = np.median(sample, axis=0)
    radius = float(np.percentile(np.linalg.norm(sample - centre, axis=1), SCENE_PERCENTILE))
    return centre, max(radius, 1e-6)


def far_point_mask(points: np.ndarray, valid: np.ndarray | None = None, factor: float = FAR_FACTOR):
    """True where a point is non-finite or farther than `factor` scene radii from the median point.

    points (..., 3); valid (...,) bool: the points that define the scene (default: the finite ones).
    Returns (...,) bool.
    """
    points = np.asarray(points)
    finite = np.isfinite(points).all(axis=-1)
    usable = finite if valid is None else finite & np.asarray(valid, bool)
    if not usable.any():
        return ~finite
    centre, radius = scene_sphere(points[usable])
    distance = np.linalg.norm(np.where(finite[..., None], points, 0.0) - centre, axis=-1)
    return ~finite | (distance > factor * radius)


def robust_box(xyz: np.ndarray) -> tuple[list[float], list[float]]:
    """(P, 3) with P >= 1 -> (box_min, box_max): the per-axis 1st / 99th percentiles."""
    lo, hi = np.percentile(np.asarray(xyz, np.float64), BOX_PERCENTILES, axis=0)
    return [float(v) for v in lo], [float(v) for v in hi]
