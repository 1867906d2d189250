"""Camera frustum line segments (world frame) for the GLB scenes and the viewer."""

from __future__ import annotations

import numpy as np


def frustum_segments(
    camera_poses: np.ndarray, intrinsics: np.ndarray, size: tuple[int, int], depth: float
) -> np.ndarray:
    """(N, 8, 2, 3) float32: per camera 4 edges apex -> image corner and 4 edges around the image
    rectangle, placed at `depth` along the optical axis. camera_poses (N, 4, 4) c2w, intrinsics (N, 3, 3)."""
    height, width = size
    corners_px = np.array([[0, 0, 1], [width, 0, 1], [width, height, 1], [0, height, 1]], np.float64) - [
        0.5,
        0.5,
        0,
    ]
    segments = np.empty((len(camera_poses), 8, 2, 3), np.float32)
    for i, (pose, K) in enumerate(zip(camera_poses.astype(np.float64), intrinsics.astype(np.float64))):
        rays = corners_px @ np.linalg.inv(K).T
        corners = (rays * depth) @ pose[:3, :3].T + pose[:3, 3]
        apex = pose[:3, 3]
        for c in range(4):
            segments[i, c] = (apex, corners[c])
            segments[i, 4 + c] = (corners[c], corners[(c + 1) % 4])
    return segments


def default_frustum_depth(xyz: np.ndarray, camera_poses: np.ndarray) -> float:
    """A frustum size that reads well: 3 % of the robust extent of the points and cameras."""
    centers = camera_poses[:, :3, 3]
    everything = np.concatenate([xyz.reshape(-1, 3), centers]) if len(xyz) else centers
    lo, hi = np.percentile(everything, [2, 98], axis=0)
    return float(max(np.linalg.norm(hi - lo) * 0.03, 1e-3))
