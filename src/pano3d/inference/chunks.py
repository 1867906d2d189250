"""The one chunk post-processor: a runner's `RawChunk` -> cameras, reconciled points, numpy.

Every model kind and both modes (whole sequence, stream) go through `chunk_geometry`:
1. cameras (`cameras_from_geometry`): a Weiszfeld focal per frame and, unless the model predicts
   its own poses (all-to-all), camera-to-world poses by Procrustes of local vs world points;
2. `reconcile_points` (unless the runner keeps official pointmaps, `RawChunk.reconcile`): a world
   point that disagrees with its own depth is put at that depth;
3. numpy on the CPU: points, confidence, depth (z of the own-camera pointmap), poses, intrinsics.
The clean-up of non-finite and far points (`inference.cleanup`) and segmentation follow.
Every step is per frame, so chunking never changes the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pano3d.geometry.cameras import default_focal, estimate_focal, intrinsics_from_focal
from pano3d.geometry.lifting import reconcile_points, robust_camera_poses
from pano3d.inference.runner import RawChunk


def cameras_from_geometry(local_points: torch.Tensor, points: torch.Tensor | None, conf: torch.Tensor | None):
    """Intrinsics (N, 3, 3) from a Weiszfeld focal per frame and c2w poses (N, 4, 4) by Procrustes."""
    height, width = local_points.shape[1:3]
    with torch.autocast(local_points.device.type, enabled=False):
        focal, degenerate = estimate_focal(local_points.float(), return_degenerate=True)
        # random or untrained weights can give focal <= 0 (DUSt3R clips at 0): fall back to 60 degrees
        fallback = torch.full_like(focal, default_focal(height, width))
        focal = torch.where(degenerate | ~torch.isfinite(focal) | (focal <= 1e-3), fallback, focal)
        intrinsics = intrinsics_from_focal(focal, height, width)
        if points is None:
            return intrinsics, None
        poses = robust_camera_poses(local_points.float(), points.float(), conf.float())
    return intrinsics, poses


@dataclass
class GeometryChunk:
    """n frames on the CPU: points (n, H, W, 3), confidence (n, H, W), depth (n, H, W),
    camera_poses (n, 4, 4) camera-to-world, intrinsics (n, 3, 3), all float32 numpy;
    mask_logits (K, n, h, w) torch (as the runner gave them); replaced: pixels put at their depth."""

    points: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray
    camera_poses: np.ndarray
    intrinsics: np.ndarray
    mask_logits: torch.Tensor
    replaced: int = 0


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(tensor.detach().float().cpu().numpy(), np.float32)


def chunk_geometry(raw: RawChunk) -> GeometryChunk:
    """Steps 1-3 of the module doc on one chunk."""
    points, replaced = raw.points, 0
    if raw.poses is None:
        intrinsics, poses = cameras_from_geometry(raw.local_points, raw.points, raw.conf)
        if raw.reconcile:
            points, replaced = reconcile_points(raw.local_points, raw.points, poses)
    else:
        intrinsics, _ = cameras_from_geometry(raw.local_points, None, None)
        poses = raw.poses
    return GeometryChunk(
        points=_numpy(points),
        confidence=_numpy(raw.conf),
        depth=_numpy(raw.local_points[..., 2]),
        camera_poses=_numpy(poses),
        intrinsics=_numpy(intrinsics),
        mask_logits=raw.mask_logits,
        replaced=int(replaced),
    )


def replaced_note(count: int) -> str:
    return f"{count} pixel(s) whose 3D point disagreed with their own depth were put at that depth"
