"""Geometric verification of a pair's matches: LO-RANSAC fundamental matrix (pycolmap).

The fundamental matrix needs no camera, so matches are kept on image evidence alone, however far
off the model's cameras are.
"""

from __future__ import annotations

import numpy as np

MIN_MATCHES = 8  # the fundamental matrix's minimal sample (7) plus one


def verified_matches(
    xy_a: np.ndarray, xy_b: np.ndarray, matches: np.ndarray, max_error: float, seed: int
) -> np.ndarray:
    """(M', 2) inlier rows of `matches` (M, 2) between keypoints xy_a (Ka, 2), xy_b (Kb, 2)."""
    import pycolmap

    if len(matches) < MIN_MATCHES:
        return matches[:0]
    options = pycolmap.RANSACOptions()
    options.max_error = float(max_error)
    options.random_seed = int(seed)
    options.num_threads = 1
    result = pycolmap.estimate_fundamental_matrix(xy_a[matches[:, 0]], xy_b[matches[:, 1]], options)
    if result is None:
        return matches[:0]
    return matches[np.asarray(result["inlier_mask"], bool)]
