"""Rigid transforms and depth -> points (torch, batched).

Conventions as in `pano3d.geometry.cameras`: OpenCV camera axes, 4x4 camera-to-world poses,
pixel (u, v) = (column, row) whose centre unprojects through K^-1 [u, v, 1]^T (no +0.5 offset).
"""

from __future__ import annotations

import torch


def se3_inverse(transforms: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (..., 4, 4) transforms (R^T, -R^T t), exact for rotations."""
    rotation = transforms[..., :3, :3]
    translation = transforms[..., :3, 3:]
    inverse = torch.zeros_like(transforms)
    inverse[..., :3, :3] = rotation.transpose(-1, -2)
    inverse[..., :3, 3:] = -rotation.transpose(-1, -2) @ translation
    inverse[..., 3, 3] = 1
    return inverse


def transform_points(transforms: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """transforms (..., 4, 4), points (..., *extra, 3) -> R p + t, same shape as `points`.

    The transforms' batch dims must prefix the points' batch dims; the extra point dims in
    between are broadcast, e.g. (B, N, 4, 4) with (B, N, H, W, 3), or (B, 4, 4) with (B, P, 3).
    """
    extra = points.dim() - 1 - (transforms.dim() - 2)
    if extra < 0:
        raise ValueError(
            f"points {tuple(points.shape)} have fewer batch dims than transforms {tuple(transforms.shape)}"
        )
    view = transforms.shape[:-2] + (1,) * extra
    rotation = transforms[..., :3, :3].reshape(*view, 3, 3)
    translation = transforms[..., :3, 3].reshape(*view, 3)
    return (rotation @ points[..., None])[..., 0] + translation


def depth_to_local_points(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Camera-frame pointmaps (..., H, W, 3) from z-depth (..., H, W) and intrinsics (..., 3, 3)."""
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
