"""Register a refined sparse scene to the model's frame and scale: robust Sim(3) onto its depth.

Each observation of a triangulated track pairs the track's point (refined frame) with the model's
3D point at that pixel (the model's depth lifted by its camera). Umeyama's Sim(3) is fitted
(first on the pairs within 5x the median distance of both point sets' medians: one low-parallax
point near infinity would otherwise shrink Umeyama's scale to ~0), the pairs with a residual above
3x the median dropped, and refitted (`iterations` times), so a few wrong matches or depth edges do
not pull it. The refined cameras and points are mapped by it; the
frames left unregistered keep the model's pose, which is in that same frame.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pano3d.geometry.alignment import Sim3, umeyama_alignment
from pano3d.refine.sparse import SparseScene


def model_points_at(points: np.ndarray, valid: np.ndarray, frame: np.ndarray, xy: np.ndarray):
    """The model's (M, 3) world points at observations (frame (M,), xy (M, 2) pixels), and (M,) bool
    where the nearest pixel is inside and valid."""
    _, height, width = valid.shape
    col = np.rint(xy[:, 0]).astype(np.int64)
    row = np.rint(xy[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    col, row = np.clip(col, 0, width - 1), np.clip(row, 0, height - 1)
    ok = inside & valid[frame, row, col]
    return np.asarray(points[frame, row, col], np.float64), ok


def fit_to_model(scene: SparseScene, points: np.ndarray, valid: np.ndarray, iterations: int = 3) -> Sim3:
    """Sim(3) taking the scene's frame onto the model's, from observations on registered frames."""
    t = scene.tracks
    xyz = scene.xyz[t.track]
    target, ok = model_points_at(points, valid, t.frame, t.xy)
    ok &= np.isfinite(xyz).all(axis=1) & scene.registered[t.frame]
    source, target = xyz[ok], target[ok]
    near = near_median(source) & near_median(target)
    sim = umeyama_alignment(*((source[near], target[near]) if near.sum() >= 3 else (source, target)))
    for _ in range(iterations):
        if sim.degenerate:
            break
        residual = np.linalg.norm(sim.apply(source) - target, axis=1)
        keep = residual <= 3.0 * np.median(residual) + 1e-12
        if keep.sum() < 3:
            break
        sim = umeyama_alignment(source[keep], target[keep])
    return sim


def near_median(xyz: np.ndarray, factor: float = 5.0) -> np.ndarray:
    """(M,) bool: points (M, 3) within `factor` x the median distance of their median point."""
    dist = np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1) if len(xyz) else np.zeros(0)
    return dist <= factor * (np.median(dist) if len(dist) else 0.0) + 1e-12


def apply_sim3(scene: SparseScene, sim: Sim3, model_poses: np.ndarray) -> SparseScene:
    """The scene mapped by `sim`; unregistered frames get the model's pose."""
    poses = np.array(scene.camera_poses, np.float64)
    out = np.array(model_poses, np.float64)
    for i in np.flatnonzero(scene.registered):
        out[i, :3, :3] = sim.rotation @ poses[i, :3, :3]
        out[i, :3, 3] = sim.apply(poses[i, :3, 3])
    xyz = sim.apply(scene.xyz)
    return replace(scene, camera_poses=out, xyz=xyz)
