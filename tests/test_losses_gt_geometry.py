"""GT pointmaps from depth / intrinsics / poses and the shared normalisations."""

from __future__ import annotations

import torch

from pano3d.geometry.transforms import (
    depth_to_local_points,
    points_in_view_frame,
    se3_inverse,
    transform_points,
)
from pano3d.losses.gt_geometry import average_distance, log_norm
from support.losses_geometry_scene import random_poses


def test_unprojection_of_known_pixels():
    depth = torch.full((1, 1, 3, 4), 2.0)
    intrinsics = torch.tensor([[[[4.0, 0, 1.0], [0, 5.0, 2.0], [0, 0, 1]]]])
    points = depth_to_local_points(depth, intrinsics)
    torch.testing.assert_close(points[0, 0, 2, 1], torch.tensor([0.0, 0.0, 2.0]))  # principal point
    torch.testing.assert_close(points[0, 0, 0, 3], torch.tensor([(3 - 1) / 4 * 2, (0 - 2) / 5 * 2, 2.0]))


def test_reference_frame_and_inverse():
    g = torch.Generator().manual_seed(0)
    poses = random_poses(g, 1, 3)
    torch.testing.assert_close(se3_inverse(poses) @ poses, torch.eye(4).expand(1, 3, 4, 4), atol=1e-5, rtol=0)
    local = torch.randn(1, 3, 2, 2, 3, generator=g)
    in_ref = points_in_view_frame(local, poses, reference_view=0)
    torch.testing.assert_close(in_ref[:, 0], local[:, 0], atol=1e-5, rtol=0)
    world = transform_points(poses, local)  # the same world point seen from view 0 ...
    torch.testing.assert_close(transform_points(se3_inverse(poses[:, :1]).expand(1, 3, 4, 4), world), in_ref)


def test_average_distance_and_log_norm():
    points = torch.tensor([[[[[3.0, 4.0, 0.0]], [[0.0, 0.0, 100.0]]]]])  # (1, 1, 2, 1, 3)
    valid = torch.tensor([[[[True], [False]]]])
    torch.testing.assert_close(average_distance(points, valid), torch.tensor([5.0]))
    torch.testing.assert_close(
        log_norm(points)[0, 0, 0, 0], torch.tensor([3.0, 4.0, 0.0]) / 5 * torch.log1p(torch.tensor(5.0))
    )
    assert torch.isfinite(log_norm(torch.zeros(1, 3))).all()
