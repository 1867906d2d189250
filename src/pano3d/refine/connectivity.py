"""Which frames a refined sparse scene registers: enough inlier points, and tied to the others.

A frame counts as registered when it has a pose, sees at least `min_points` inlier observations,
and belongs to the largest group of frames linked by shared inlier tracks (two frames are linked
when at least `min_shared` tracks have inlier observations in both). A group of frames that shares
no tracks with the rest is not tied to it by any image evidence: a bundle adjustment leaves their
relative placement wherever it started (the model's cameras), so only one group can be trusted.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pano3d.refine.sparse import SparseScene

MIN_SHARED_TRACKS = 15


def shared_tracks(scene: SparseScene, inliers: np.ndarray) -> np.ndarray:
    """(N, N) int: tracks with inlier observations in both frames (diagonal: each frame's own)."""
    t = scene.tracks
    num = len(scene.registered)
    if not inliers.any():
        return np.zeros((num, num), np.int64)
    seen = coo_matrix(
        (np.ones(int(inliers.sum())), (t.track[inliers], t.frame[inliers])), shape=(t.num_tracks, num)
    ).tocsr()
    seen.data[:] = 1.0  # a track seen twice by one frame counts once
    return np.rint((seen.T @ seen).toarray()).astype(np.int64)


def registered_frames(
    scene: SparseScene, inliers: np.ndarray, min_points: int, min_shared: int = MIN_SHARED_TRACKS
) -> np.ndarray:
    """(N,) bool (module doc); inliers (M,) bool over `scene.tracks`' observations."""
    counts = np.bincount(scene.tracks.frame[inliers], minlength=len(scene.registered))
    ok = scene.registered & (counts >= min_points)
    if ok.sum() < 2:
        return ok
    shared = shared_tracks(scene, inliers)
    linked = (shared >= min_shared) & ok[:, None] & ok[None, :]
    np.fill_diagonal(linked, False)
    _, label = connected_components(coo_matrix(linked), directed=False)
    sizes = np.bincount(label[ok], minlength=label.max() + 1)
    # the largest group; among equal ones the one with the most inlier observations
    weight = np.bincount(label[ok], weights=counts[ok], minlength=label.max() + 1)
    best = max(range(len(sizes)), key=lambda g: (sizes[g], weight[g]))
    return ok & (label == best)
