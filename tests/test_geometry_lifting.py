"""Robust camera poses and global points that agree with their own depth (pano3d.geometry.lifting)."""

from __future__ import annotations

import math

import torch

from pano3d.geometry.cameras import pose_matrix
from pano3d.geometry.lifting import local_to_world, reconcile_points, relative_residual, robust_camera_poses


def _rotation(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _frames(num: int = 3, size: int = 32, outlier_every: int = 16):
    """Consistent local / global pointmaps, then the pixel (2, 10) of each 16x16 patch pushed far."""
    generator = torch.Generator().manual_seed(0)
    local = torch.rand(num, size, size, 3, generator=generator) - 0.5
    local[..., 2] = 2.0 + 3.0 * torch.rand(num, size, size, generator=generator)
    poses = torch.stack(
        [pose_matrix(_rotation(0.2 * i)[None], torch.tensor([[0.3 * i, 0.0, 0.1]]))[0] for i in range(num)]
    )
    points = local_to_world(local, poses)
    bad = torch.zeros(num, size, size, dtype=torch.bool)
    bad[:, 2::outlier_every, 10::outlier_every] = True
    points = torch.where(bad[..., None], points * 400.0, points)  # kilometres away, on a grid
    return local, points, poses, bad


def test_robust_poses_ignore_a_grid_of_inconsistent_pixels():
    local, points, poses, _ = _frames()
    conf = torch.full(local.shape[:-1], 2.0)
    plain = robust_camera_poses(local, points, conf, rtol=float("inf"))  # no rejection: the old fit
    robust = robust_camera_poses(local, points, conf)
    assert (plain - poses).abs().max() > 0.1
    torch.testing.assert_close(robust, poses, atol=1e-4, rtol=0)


def test_reconcile_puts_exactly_the_inconsistent_points_at_their_own_depth():
    local, points, poses, bad = _frames()
    fixed, replaced = reconcile_points(local, points, poses)
    assert replaced == int(bad.sum()) == 3 * 4
    torch.testing.assert_close(fixed, local_to_world(local, poses), atol=1e-5, rtol=0)
    assert torch.equal(fixed[~bad], points[~bad])
    assert relative_residual(local, fixed, poses).max() < 1e-5
    same, none = reconcile_points(local, fixed, poses)
    assert none == 0 and same is fixed
