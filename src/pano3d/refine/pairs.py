"""Which frames to match: pairs chosen from the model's own cameras and depth (co-visibility).

co-visibility(i, j) = the fraction of a grid of frame i's pixels whose 3D point (the model's depth
lifted by its camera) projects into frame j, in front of it. A pair's score is the smaller of its
two directions. Every frame is matched with its `per_frame` best partners and with the next frame
(input order is usually capture order, a safety net where the model's cameras are far off); with
at most `exhaustive_below` frames every pair is matched.
"""

from __future__ import annotations

import numpy as np


def frame_depth(points: np.ndarray, camera_poses: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
    """(N, H, W) camera z of each pixel: the prediction's depth, else its points seen from its poses."""
    if depth is not None:
        return np.asarray(depth, np.float64)
    w2c = np.linalg.inv(np.asarray(camera_poses, np.float64))
    return np.einsum("nj,nhwj->nhw", w2c[:, 2, :3], points) + w2c[:, None, None, 2, 3]


def covisibility(
    points: np.ndarray, valid: np.ndarray, camera_poses: np.ndarray, intrinsics: np.ndarray, stride: int = 8
) -> np.ndarray:
    """(N, N) co-visibility fractions from points (N, H, W, 3) world, valid (N, H, W) bool,
    c2w poses (N, 4, 4) and intrinsics (N, 3, 3); the diagonal is 1."""
    num, height, width = valid.shape
    w2c = np.linalg.inv(np.asarray(camera_poses, np.float64))
    K = np.asarray(intrinsics, np.float64)
    grid = np.asarray(points, np.float64)[:, ::stride, ::stride].reshape(num, -1, 3)
    keep = np.asarray(valid)[:, ::stride, ::stride].reshape(num, -1)
    out = np.eye(num)
    for i in range(num):
        xyz = grid[i][keep[i]]
        if not len(xyz):
            continue
        for j in range(num):
            if i == j:
                continue
            cam = xyz @ w2c[j, :3, :3].T + w2c[j, :3, 3]
            z = cam[:, 2]
            front = z > 1e-9
            u = K[j, 0, 0] * cam[front, 0] / z[front] + K[j, 0, 2]
            v = K[j, 1, 1] * cam[front, 1] / z[front] + K[j, 1, 2]
            inside = (u > -0.5) & (u < width - 0.5) & (v > -0.5) & (v < height - 0.5)
            out[i, j] = inside.sum() / len(xyz)
    return out


def select_pairs(score: np.ndarray, per_frame: int, exhaustive_below: int) -> list[tuple[int, int]]:
    """Frame pairs (i < j) to match from an (N, N) co-visibility matrix, sorted."""
    num = len(score)
    if num <= exhaustive_below:
        return [(i, j) for i in range(num) for j in range(i + 1, num)]
    sym = np.minimum(score, score.T)
    np.fill_diagonal(sym, -1.0)
    chosen = {(i, i + 1) for i in range(num - 1)}
    for i in range(num):
        for j in np.argsort(-sym[i], kind="stable")[:per_frame]:
            if sym[i, j] > 0:
                chosen.add((min(i, int(j)), max(i, int(j))))
    return sorted(chosen)
