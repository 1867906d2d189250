"""The dense result re-built on refined cameras: per-view depth fitted to the triangulated points.

For a registered frame i, every inlier observation of a triangulated point X gives the refined
depth z = (the camera-i z of X) against the model's depth d at that pixel. The frame's depth is
re-scaled d' = s_i d (median of z / d), or d' = s_i d + b_i (least squares on the pairs within 3x
the median residual of a first fit) for a model that is not metric up to scale. A frame with too
few pairs takes the median scale of the others. Then every pixel is lifted again,
point = pose_i (d' K_i^-1 [u, v, 1]); labels are per pixel, so they stay pixel-aligned; confidences
are kept. Unregistered frames keep the model's points (the model's pose is kept for them).
"""

from __future__ import annotations

import numpy as np

from pano3d.refine.sparse import SparseScene, project


def fit_depth(z: np.ndarray, d: np.ndarray, shift: bool) -> tuple[float, float]:
    """(scale, shift) with z ~ scale * d + shift (shift 0 unless `shift`)."""
    if not shift:
        return float(np.median(z / d)), 0.0
    A = np.stack([d, np.ones_like(d)], axis=1)
    coef = np.linalg.lstsq(A, z, rcond=None)[0]
    residual = np.abs(A @ coef - z)
    keep = residual <= 3.0 * np.median(residual) + 1e-12
    if keep.sum() >= 3:
        coef = np.linalg.lstsq(A[keep], z[keep], rcond=None)[0]
    return float(coef[0]), float(coef[1])


def depth_fits(
    scene: SparseScene, depth: np.ndarray, inlier: np.ndarray, min_points: int, shift: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (scale (N,), shift (N,)) of the model's depth (N, H, W) onto the scene's points;
    inlier (M,) bool marks the observations to use."""
    num, height, width = depth.shape
    t = scene.tracks
    scale, offset, fitted = np.ones(num), np.zeros(num), np.zeros(num, bool)
    _, z = project(np.nan_to_num(scene.xyz[t.track]), t.frame, scene.camera_poses, scene.intrinsics)
    col = np.clip(np.rint(t.xy[:, 0]).astype(np.int64), 0, width - 1)
    row = np.clip(np.rint(t.xy[:, 1]).astype(np.int64), 0, height - 1)
    d = depth[t.frame, row, col]
    usable = inlier & (z > 0) & (d > 0) & np.isfinite(d) & np.isfinite(scene.xyz[t.track]).all(axis=1)
    for i in np.flatnonzero(scene.registered):
        rows = np.flatnonzero(usable & (t.frame == i))
        if len(rows) >= min_points:
            scale[i], offset[i] = fit_depth(z[rows], d[rows], shift)
            fitted[i] = scale[i] > 0
    if fitted.any():
        fallback = float(np.median(scale[fitted]))
        for i in np.flatnonzero(scene.registered & ~fitted):
            scale[i], offset[i] = fallback, 0.0
    return scale, offset


def relift(
    depth: np.ndarray,
    points: np.ndarray,
    camera_poses: np.ndarray,
    intrinsics: np.ndarray,
    registered: np.ndarray,
    scale: np.ndarray,
    offset: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, H, W, 3) float32, depth (N, H, W) float32) on the refined cameras; pixels without
    depth (<= 0) and unregistered frames keep their points."""
    num, height, width = depth.shape
    out_points = np.array(points, np.float32)
    out_depth = np.array(depth, np.float32)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    for i in np.flatnonzero(registered):
        K = np.asarray(intrinsics[i], np.float64)
        d = np.asarray(depth[i], np.float64)
        has = d > 0
        new = scale[i] * d + offset[i]
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
        cam = rays * new[..., None]
        pose = np.asarray(camera_poses[i], np.float64)
        world = cam @ pose[:3, :3].T + pose[:3, 3]
        out_points[i][has] = world[has]
        out_depth[i][has] = new[has]
    return out_points, out_depth
