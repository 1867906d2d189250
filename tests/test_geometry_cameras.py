"""Cameras from pointmaps (Weiszfeld focal, weighted Procrustes) and the pinhole helpers."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from safetensors.torch import load_file

from pano3d.geometry.cameras import (
    camera_poses_from_pointmaps,
    default_focal,
    estimate_focal,
    intrinsics_from_focal,
    pose_matrix,
    project_points,
    rigid_registration,
    unproject_depth,
)
from pano3d.geometry.transforms import transform_points

FIXTURES = Path(__file__).parent / "fixtures" / "must3r"


def _random_rotation(generator: torch.Generator, n: int) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(n, 3, 3, generator=generator))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))[:, None, :]
    return q * torch.det(q)[:, None, None]


def test_synthetic_fixture_focal_and_pose():
    data = load_file(FIXTURES / "postprocess_synthetic.safetensors")
    focal = estimate_focal(data["pts3d_local"])
    assert torch.allclose(focal, data["focal"], rtol=1e-4)
    assert torch.allclose(focal, torch.full_like(focal, float(data["gt.focal"])), rtol=1e-4)
    poses = camera_poses_from_pointmaps(data["pts3d_local"], data["pts3d"], data["conf"])
    assert (poses - data["c2w"]).abs().max() < 1e-4
    assert (poses[0, :, :3, :3] - data["gt.R"]).abs().max() < 1e-4
    assert (poses[0, :, :3, 3] - data["gt.t"]).abs().max() < 1e-4


def test_registration_recovers_a_known_rigid_motion_with_weights():
    g = torch.Generator().manual_seed(3)
    R = _random_rotation(g, 4)
    t = torch.randn(4, 3, generator=g)
    src = torch.randn(4, 100, 3, generator=g)
    dst = torch.einsum("bij,bpj->bpi", R, src) + t[:, None]
    weights = torch.rand(4, 100, generator=g)
    dst_noisy = dst.clone()
    dst_noisy[:, :10] += 50.0  # outliers with zero weight must not matter
    weights[:, :10] = 0.0
    R_hat, t_hat = rigid_registration(src, dst_noisy, weights)
    assert torch.allclose(R_hat, R, atol=1e-4) and torch.allclose(t_hat, t, atol=1e-4)
    assert torch.allclose(torch.det(R_hat), torch.ones(4), atol=1e-5)


def test_registration_never_returns_a_reflection():
    g = torch.Generator().manual_seed(4)
    src = torch.randn(1, 50, 3, generator=g)
    mirrored = src * torch.tensor([1.0, 1.0, -1.0])
    R, _ = rigid_registration(src, mirrored)
    assert torch.det(R) > 0


def test_degenerate_inputs_fall_back_without_crashing():
    same = torch.ones(2, 20, 3)
    R, t, degenerate = rigid_registration(same, same + 1.0, return_degenerate=True)
    assert degenerate.all() and torch.equal(R, torch.eye(3).expand(2, 3, 3))
    assert torch.allclose(t, torch.ones(2, 3))
    src = torch.randn(1, 20, 3)
    R, t, degenerate = rigid_registration(src, src, torch.zeros(1, 20), return_degenerate=True)
    assert degenerate.all() and torch.isfinite(R).all() and torch.equal(t, torch.zeros(1, 3))
    nan_points = torch.full((1, 20, 3), float("nan"))
    R, t = rigid_registration(nan_points, nan_points)
    assert torch.isfinite(R).all() and torch.isfinite(t).all()

    flat = torch.zeros(1, 8, 8, 3)  # z = 0 everywhere
    focal, bad = estimate_focal(flat, return_degenerate=True)
    assert bad.all() and torch.allclose(focal, torch.tensor([default_focal(8, 8)]))
    focal = estimate_focal(torch.full((2, 8, 8, 3), float("nan")))
    assert torch.isfinite(focal).all()
    poses = camera_poses_from_pointmaps(nan_points.view(1, 4, 5, 3), nan_points.view(1, 4, 5, 3))
    assert torch.equal(poses, torch.eye(4)[None])


def test_focal_of_an_ideal_pinhole_pointmap():
    K = intrinsics_from_focal(torch.tensor([40.0, 70.0]), 24, 32)
    depth = 1.0 + torch.rand(2, 24, 32)
    local = unproject_depth(depth, K)
    assert torch.allclose(estimate_focal(local), torch.tensor([40.0, 70.0]), rtol=1e-4)
    clipped = estimate_focal(local, min_focal=1.0)
    assert clipped[0] >= default_focal(24, 32) - 1e-4


def test_unproject_project_roundtrip_and_intrinsics():
    K = intrinsics_from_focal(torch.tensor([50.0]), 48, 64)
    assert torch.equal(K[0], torch.tensor([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]))
    depth = 2.0 + torch.rand(1, 48, 64)
    pts = unproject_depth(depth, K)
    assert torch.allclose(pts[0, 24, 32], torch.tensor([0.0, 0.0, float(depth[0, 24, 32])]))
    uv, z = project_points(pts, K)
    v, u = torch.meshgrid(torch.arange(48.0), torch.arange(64.0), indexing="ij")
    assert torch.allclose(uv[0], torch.stack((u, v), -1), atol=1e-4) and torch.allclose(z, depth)
    assert math.isclose(default_focal(48, 64), 64 / (2 * math.tan(math.radians(30))), rel_tol=1e-9)


def test_transform_points_broadcasts_over_pixel_dims():
    g = torch.Generator().manual_seed(5)
    R = _random_rotation(g, 6).view(2, 3, 3, 3)
    t = torch.randn(2, 3, 3, generator=g)
    T = pose_matrix(R, t)
    pts = torch.randn(2, 3, 4, 5, 3, generator=g)
    out = transform_points(T, pts)
    manual = torch.einsum("bnij,bnhwj->bnhwi", R, pts) + t[:, :, None, None]
    assert torch.allclose(out, manual, atol=1e-6)
    back = transform_points(torch.linalg.inv(T), out)
    assert torch.allclose(back, pts, atol=1e-5)
