"""Ground-truth pointmaps and the normalisations shared by the geometric losses.

Pixel convention (OpenCV, as DUSt3R / MUSt3R): pixel (u, v) = (column, row) index, whose centre
unprojects through K^-1 [u, v, 1]^T; intrinsics are those of the image resolution (H, W).
"""

from __future__ import annotations

import torch


def se3_inverse(transforms: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (..., 4, 4) transforms."""
    rotation = transforms[..., :3, :3]
    translation = transforms[..., :3, 3:]
    inverse = torch.zeros_like(transforms)
    inverse[..., :3, :3] = rotation.transpose(-1, -2)
    inverse[..., :3, 3:] = -rotation.transpose(-1, -2) @ translation
    inverse[..., 3, 3] = 1
    return inverse


def transform_points(transforms: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (B, N, 4, 4) transforms to (B, N, H, W, 3) points."""
    rotation = transforms[..., None, None, :3, :3]
    translation = transforms[..., None, None, :3, 3]
    return (rotation @ points[..., None])[..., 0] + translation


def depth_to_local_points(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Camera-frame pointmaps (B, N, H, W, 3) from depth (B, N, H, W) and intrinsics (B, N, 3, 3)."""
    height, width = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(height, device=depth.device, dtype=depth.dtype),
        torch.arange(width, device=depth.device, dtype=depth.dtype),
        indexing="ij",
    )
    pixels = torch.stack([u, v, torch.ones_like(u)], dim=-1)  # (H, W, 3)
    rays = (torch.linalg.inv(intrinsics.to(depth.dtype))[..., None, None, :, :] @ pixels[..., None])[..., 0]
    return rays * depth[..., None]


def points_in_view_frame(
    local_points: torch.Tensor, camera_poses: torch.Tensor, reference_view: int = 0
) -> torch.Tensor:
    """Express every view's local points (B, N, H, W, 3) in the camera frame of `reference_view`
    using camera-to-world poses (B, N, 4, 4)."""
    world_to_reference = se3_inverse(camera_poses[:, reference_view : reference_view + 1])
    return transform_points(world_to_reference @ camera_poses, local_points)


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
