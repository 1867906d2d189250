"""Small random RGB-D sequences with exact GT geometry, shared by the geometric-loss tests."""

from __future__ import annotations

import torch

from pano3d.geometry.transforms import depth_to_local_points, points_in_view_frame


def random_rotation(generator: torch.Generator, count: int) -> torch.Tensor:
    """(count, 3, 3) rotations of up to ~0.5 rad."""
    axis_angle = torch.rand(count, 3, generator=generator) - 0.5
    skew = torch.zeros(count, 3, 3)
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axis_angle[:, 2], axis_angle[:, 1], -axis_angle[:, 0]
    skew = skew - skew.transpose(1, 2)
    return torch.linalg.matrix_exp(skew)


def random_poses(generator: torch.Generator, batch: int, views: int) -> torch.Tensor:
    poses = torch.eye(4).repeat(batch, views, 1, 1)
    poses[..., :3, :3] = random_rotation(generator, batch * views).view(batch, views, 3, 3)
    poses[..., :3, 3] = torch.randn(batch, views, 3, generator=generator) * 0.5
    return poses


def make_scene(
    batch: int = 2, views: int = 3, height: int = 6, width: int = 8, seed: int = 0, smooth: bool = False
) -> dict:
    """depth (metres, some invalid; random, or a slanted plane if `smooth`), intrinsics, c2w poses,
    and the exact GT pointmaps."""
    g = torch.Generator().manual_seed(seed)
    if smooth:
        ramp = torch.arange(width) * 0.01 + torch.arange(height)[:, None] * 0.005
        depth = (2 + ramp).expand(batch, views, height, width).clone()
    else:
        depth = 1 + 2 * torch.rand(batch, views, height, width, generator=g)
    depth[torch.rand(depth.shape, generator=g) < 0.15] = 0.0
    intrinsics = torch.tensor([[8.0, 0, width / 2], [0, 8.0, height / 2], [0, 0, 1]]).expand(
        batch, views, 3, 3
    )
    poses = random_poses(g, batch, views)
    local = depth_to_local_points(depth, intrinsics)
    return {
        "depth": depth,
        "intrinsics": intrinsics.clone(),
        "camera_poses": poses,
        "local": local,
        "global": points_in_view_frame(local, poses, 0),
    }
