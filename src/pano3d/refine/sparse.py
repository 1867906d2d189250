"""The sparse scene being refined: cameras, tracks and their 3D points, as numpy arrays.

Pixel coordinates follow pano3d (the top-left pixel's centre at (0, 0)); pycolmap's +0.5 offset is
added and removed where its models are built and read (`pano3d.refine.bundle`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pano3d.refine.tracks import Tracks


@dataclass
class SparseScene:
    """intrinsics (N, 3, 3), camera_poses (N, 4, 4) camera-to-world (OpenCV axes); xyz (T, 3) world
    point of each track (NaN where it has none); registered (N,) bool: frames with a refined pose."""

    intrinsics: np.ndarray
    camera_poses: np.ndarray
    tracks: Tracks
    xyz: np.ndarray
    registered: np.ndarray

    def with_tracks(self, keep: np.ndarray) -> SparseScene:
        """Only the observations `keep` (M,) bool (tracks left with < 2 frames dropped)."""
        kept, old = self.tracks.subset(keep)
        return replace(self, tracks=kept, xyz=self.xyz[old])


def rescale_pixels(xy: np.ndarray, factor: float) -> np.ndarray:
    """Pixel coordinates on a grid `factor` times finer (pixel centres at integers): (x + 0.5) f - 0.5."""
    return (np.asarray(xy, np.float64) + 0.5) * factor - 0.5


def rescale_intrinsics(intrinsics: np.ndarray, factor: float) -> np.ndarray:
    """(N, 3, 3) intrinsics of the same cameras on a grid `factor` times finer."""
    K = np.array(intrinsics, np.float64)
    K[:, :2, :2] *= factor
    K[:, :2, 2] = rescale_pixels(K[:, :2, 2], factor)
    return K


def rescale_scene(scene: SparseScene, factor: float) -> SparseScene:
    """The scene with its intrinsics and observations on a grid `factor` times finer."""
    tracks = replace(scene.tracks, xy=rescale_pixels(scene.tracks.xy, factor))
    return replace(scene, intrinsics=rescale_intrinsics(scene.intrinsics, factor), tracks=tracks)


def project(
    xyz: np.ndarray, frame: np.ndarray, camera_poses: np.ndarray, intrinsics: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) seen by frames (M,) -> pixels (M, 2) and camera depth z (M,)."""
    w2c = np.linalg.inv(np.asarray(camera_poses, np.float64))[frame]
    cam = np.einsum("mij,mj->mi", w2c[:, :3, :3], xyz) + w2c[:, :3, 3]
    K = np.asarray(intrinsics, np.float64)[frame]
    z = cam[:, 2]
    safe = np.where(np.abs(z) > 1e-12, z, 1e-12)
    with np.errstate(over="ignore", invalid="ignore"):  # far or degenerate points: inf, caught later
        u = K[:, 0, 0] * cam[:, 0] / safe + K[:, 0, 2]
        v = K[:, 1, 1] * cam[:, 1] / safe + K[:, 1, 2]
    return np.stack([u, v], axis=1), z


def observation_errors(scene: SparseScene) -> np.ndarray:
    """(M,) reprojection error in pixels of every observation (inf behind the camera or without a point)."""
    t = scene.tracks
    if not len(t.track):
        return np.zeros(0)
    xyz = scene.xyz[t.track]
    uv, z = project(np.nan_to_num(xyz), t.frame, scene.camera_poses, scene.intrinsics)
    error = np.linalg.norm(uv - t.xy, axis=1)
    bad = ~np.isfinite(xyz).all(axis=1) | (z <= 1e-9) | ~np.isfinite(error)
    return np.where(bad, np.inf, error)


def triangulate(
    tracks: Tracks, camera_poses: np.ndarray, intrinsics: np.ndarray, frames: np.ndarray | None = None
) -> np.ndarray:
    """(T, 3) linear multi-view (DLT) triangulation of every track from the observations of
    `frames` ((N,) bool, default all: the frames with a pose); NaN where it is degenerate, seen by
    fewer than two of them or behind one of them."""
    num = tracks.num_tracks
    use = np.ones(len(tracks.track), bool) if frames is None else np.asarray(frames, bool)[tracks.frame]
    if num == 0:
        return np.zeros((0, 3))
    w2c = np.linalg.inv(np.asarray(camera_poses, np.float64))
    P = np.einsum("nij,njk->nik", np.asarray(intrinsics, np.float64), w2c[:, :3, :])[
        tracks.frame
    ]  # (M, 3, 4)
    x, y = tracks.xy[:, 0:1], tracks.xy[:, 1:2]
    rows = np.stack([x * P[:, 2] - P[:, 0], y * P[:, 2] - P[:, 1]], axis=1)  # (M, 2, 4)
    rows /= np.maximum(np.linalg.norm(rows, axis=2, keepdims=True), 1e-12)
    normal = np.einsum("mri,mrj->mij", rows, rows) * use[:, None, None]
    system = np.zeros((num, 4, 4))
    np.add.at(system, tracks.track, normal)
    _, vectors = np.linalg.eigh(system)
    homogeneous = vectors[:, :, 0]
    w = homogeneous[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xyz = homogeneous[:, :3] / w[:, None]
    _, z = project(np.nan_to_num(xyz[tracks.track]), tracks.frame, camera_poses, intrinsics)
    behind = np.zeros(num, bool)
    np.logical_or.at(behind, tracks.track, use & (z <= 1e-9))
    views = np.bincount(tracks.track[use], minlength=num)
    xyz[behind | (views < 2) | (np.abs(w) < 1e-12) | ~np.isfinite(xyz).all(axis=1)] = np.nan
    return xyz


def mean_error(errors: np.ndarray) -> float:
    finite = errors[np.isfinite(errors)]
    return float(finite.mean()) if finite.size else float("nan")
