"""Observations (tracks) of exported points, for the COLMAP model.

Every exported point comes from a known pixel of a known frame: that pixel is its first observation.
It is also observed in every other frame where it projects, in front of the camera, onto a kept
pixel whose predicted depth agrees with the point's depth there (within `depth_rtol`). Observations
are at pixel centres in COLMAP's convention (the top-left pixel's centre is (0.5, 0.5); pano3d's
intrinsics put it at (0, 0)), so each reprojection error is the model's own disagreement between
its point, its camera and its pixel grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PIXEL_CENTRE = 0.5  # COLMAP pixel (col, row) has its centre at (col + 0.5, row + 0.5)


@dataclass
class Tracks:
    """M observations: point (M,) index into the cloud, frame (M,) 0-based, xy (M, 2) COLMAP pixel
    coordinates, error (M,) reprojection error in pixels; sorted by frame, then by point."""

    point: np.ndarray
    frame: np.ndarray
    xy: np.ndarray
    error: np.ndarray

    def point_errors(self, num_points: int) -> np.ndarray:
        """(P,) mean reprojection error of each point's track (0 for a point without one)."""
        total = np.bincount(self.point, weights=self.error, minlength=num_points)
        count = np.bincount(self.point, minlength=num_points)
        return np.divide(total, count, out=np.zeros(num_points), where=count > 0)


def project(xyz: np.ndarray, world_to_camera: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) world points -> (P, 2) COLMAP pixel coordinates and (P,) camera depth z."""
    cam = xyz @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    z = cam[:, 2]
    safe = np.where(np.abs(z) > 1e-12, z, 1e-12)
    u = K[0, 0] * cam[:, 0] / safe + K[0, 2] + PIXEL_CENTRE
    v = K[1, 1] * cam[:, 1] / safe + K[1, 2] + PIXEL_CENTRE
    return np.stack([u, v], axis=1), z


def build_tracks(
    xyz: np.ndarray,
    source_index: np.ndarray,
    camera_poses: np.ndarray,
    intrinsics: np.ndarray,
    depth: np.ndarray,
    kept: np.ndarray,
    depth_rtol: float = 0.05,
    max_frames: int = 64,
) -> Tracks:
    """Observations of P points. xyz (P, 3) world; source_index (P,) flat index into (N, H, W);
    camera_poses (N, 4, 4) c2w; intrinsics (N, 3, 3) (pixel centres at integers); depth (N, H, W)
    predicted camera z; kept (N, H, W) bool, the exported pixels. Other frames than a point's own are
    searched only when N <= max_frames (the cost is P x N)."""
    num, height, width = depth.shape
    xyz = np.asarray(xyz, np.float64)
    source_index = np.asarray(source_index, np.int64)
    w2c = np.linalg.inv(np.asarray(camera_poses, np.float64))
    K = np.asarray(intrinsics, np.float64)
    frame_of = source_index // (height * width)
    pixel = source_index % (height * width)
    points, frames, xys = [np.arange(len(xyz))], [frame_of], []
    own_xy = np.stack([pixel % width, pixel // width], axis=1).astype(np.float64) + PIXEL_CENTRE
    xys.append(own_xy)
    if num <= max_frames:
        for j in range(num):
            uv, z = project(xyz, w2c[j], K[j])
            col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
            inside = (frame_of != j) & (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
            index = np.flatnonzero(inside)
            r, c = row[index], col[index]
            observed = depth[j, r, c]
            agree = kept[j, r, c] & (np.abs(z[index] - observed) <= depth_rtol * np.abs(observed))
            index = index[agree]
            points.append(index)
            frames.append(np.full(len(index), j, np.int64))
            xys.append(np.stack([c[agree], r[agree]], axis=1).astype(np.float64) + PIXEL_CENTRE)
    point = np.concatenate(points)
    frame = np.concatenate(frames)
    xy = np.concatenate(xys)
    order = np.lexsort((point, frame))
    point, frame, xy = point[order], frame[order], xy[order]
    error = np.empty(len(point))
    for j in range(num):
        rows = np.flatnonzero(frame == j)
        if len(rows):
            projected, _ = project(xyz[point[rows]], w2c[j], K[j])
            error[rows] = np.linalg.norm(projected - xy[rows], axis=1)
    return Tracks(point, frame, xy, error)
