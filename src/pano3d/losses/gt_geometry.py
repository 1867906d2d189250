"""The normalisations shared by the geometric losses (GT pointmaps: `pano3d.geometry.transforms`)."""

from __future__ import annotations

import torch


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
