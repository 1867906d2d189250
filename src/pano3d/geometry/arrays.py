"""Camera and image-grid helpers on numpy arrays (evaluation and dataset readers).

Conventions as in `pano3d.geometry.cameras`: OpenCV camera axes, 4x4 camera-to-world poses,
integer pixel coordinates (pixel centres at integers); resizing keeps pixel centres aligned.
"""

from __future__ import annotations

import numpy as np


def nearest_indices(in_size: int, out_size: int) -> np.ndarray:
    """Source index of each output index of a nearest resize: floor((i + 0.5) * in / out)."""
    return np.minimum(((np.arange(out_size) + 0.5) * in_size / out_size).astype(np.int64), in_size - 1)


def nearest_resize(values: np.ndarray, size: tuple[int, int], axis: int = 0) -> np.ndarray:
    """Nearest-neighbour resize by pixel-centre sampling (no anti-aliasing) of the two axes
    `axis`, `axis + 1`: (H, W, ...) with axis 0, (N, H, W, ...) with axis 1 -> (..., size, ...).
    Returns `values` itself when it already has that size."""
    h, w = values.shape[axis : axis + 2]
    if (h, w) == tuple(size):
        return values
    index = (slice(None),) * axis
    rows, cols = nearest_indices(h, size[0]), nearest_indices(w, size[1])
    return values[(*index, rows[:, None], cols[None, :])]


def scale_intrinsics(
    intrinsics: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]
) -> np.ndarray:
    """Intrinsics (..., 3, 3) (float64 copy) for images resized from (H, W) to (h, w), pixel centres
    kept aligned: f * s, c -> (c + 0.5) * s - 0.5."""
    k = np.array(intrinsics, np.float64, copy=True)
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    k[..., 0, 0] *= sx
    k[..., 0, 1] *= sx
    k[..., 1, 1] *= sy
    k[..., 0, 2] = (k[..., 0, 2] + 0.5) * sx - 0.5
    k[..., 1, 2] = (k[..., 1, 2] + 0.5) * sy - 0.5
    return k


def lift_depth(depth: np.ndarray, intrinsics: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """World points (N, H, W, 3) float64 of every pixel of depth (N, H, W), intrinsics (N, 3, 3),
    camera-to-world (N, 4, 4) (depth 0 gives the camera centre; non-finite inputs stay non-finite,
    without a warning)."""
    n, h, w = depth.shape
    v, u = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij")
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)  # (H, W, 3)
    c2w = np.asarray(c2w, np.float64)
    with np.errstate(invalid="ignore"):
        rays = np.einsum("nij,hwj->nhwi", np.linalg.inv(intrinsics), pixels)
        camera_points = rays * np.asarray(depth, np.float64)[..., None]
        return np.einsum("nij,nhwj->nhwi", c2w[:, :3, :3], camera_points) + c2w[:, None, None, :3, 3]
