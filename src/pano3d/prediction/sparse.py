"""`SparseTracks`: measured feature tracks of a refined prediction (`pano3d predict --refine`).

The COLMAP export writes these instead of tracks made from the model's own points, so its
observations are real image features and its errors their reprojection errors on the refined
cameras. Pixel coordinates follow pano3d (the top-left pixel's centre at (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SparseTracks:
    """P points, M observations: xyz (P, 3) float64 world; rgb (P, 3) uint8; error (P,) mean
    reprojection error (pixels); obs_point (M,) int64 index into the points; obs_frame (M,) int64;
    obs_xy (M, 2) float64 pixels. Observations sorted by frame, then point."""

    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    obs_point: np.ndarray
    obs_frame: np.ndarray
    obs_xy: np.ndarray

    KEYS = ("xyz", "rgb", "error", "obs_point", "obs_frame", "obs_xy")
    DTYPES = (np.float64, np.uint8, np.float64, np.int64, np.int64, np.float64)

    def to_arrays(self, prefix: str = "sparse_") -> dict[str, np.ndarray]:
        return {prefix + k: np.asarray(getattr(self, k), t) for k, t in zip(self.KEYS, self.DTYPES)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "sparse_") -> SparseTracks | None:
        if prefix + "xyz" not in arrays:
            return None
        return cls(*(np.asarray(arrays[prefix + k], t) for k, t in zip(cls.KEYS, cls.DTYPES)))
