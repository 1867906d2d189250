"""The normalisations shared by the geometric losses (GT pointmaps: `pano3d.geometry.transforms`)."""

from __future__ import annotations

import torch

from pano3d.geometry.transforms import depth_to_local_points


def gt_local_points(
    depth: torch.Tensor, intrinsics: torch.Tensor, view_valid: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """GT of both geometry losses: depth (B, N, H, W) (0 / non-finite = invalid), intrinsics
    (B, N, 3, 3), view_valid optional (B, N) bool -> (valid (B, N, H, W) bool, camera-frame
    pointmaps (B, N, H, W, 3) float32, zero depth where invalid)."""
    depth = depth.float()
    valid = torch.isfinite(depth) & (depth > 0)
    if view_valid is not None:
        valid = valid & view_valid.to(device=depth.device, dtype=torch.bool)[:, :, None, None]
    return valid, depth_to_local_points(depth.nan_to_num(0.0), intrinsics.float())


def average_distance(points: torch.Tensor, valid: torch.Tensor, min_value: float = 1e-8) -> torch.Tensor:
    """Mean distance to the origin of the valid points of each sequence: (B, N, H, W, 3) -> (B,)."""
    weights = valid.to(points.dtype)
    total = (points.norm(dim=-1) * weights).flatten(1).sum(dim=1)
    count = weights.flatten(1).sum(dim=1)
    return (total / count.clamp(min=1)).clamp(min=min_value)


def log_norm(points: torch.Tensor) -> torch.Tensor:
    """xyz / |xyz| * log1p(|xyz|) (MUSt3R's `apply_log_to_norm`)."""
    distance = points.norm(dim=-1, keepdim=True)
    return points / distance.clamp(min=1e-8) * torch.log1p(distance)
