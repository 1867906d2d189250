"""Pi3 losses: scale-invariant local points, relative cameras, normals, confidence."""

from __future__ import annotations

import pytest
import torch

from pano3d.backbones.base import GeometryOutput
from pano3d.losses.config import AllToAllGeometryConfig
from pano3d.losses.geometry_all_to_all import (
    all_to_all_geometry_loss,
    all_to_all_geometry_loss_from_batch,
    conf_logits_from_conf,
    optimal_scale,
    weighted_median,
)
from support.losses_geometry_scene import make_scene, random_poses


def _loss(scene, local, poses, conf_logits=None, **kwargs):
    return all_to_all_geometry_loss(
        local, poses, conf_logits, scene["depth"], scene["intrinsics"], scene["camera_poses"], **kwargs
    )


def _similar_prediction(scene, factor: float, seed: int = 0):
    """GT local points / poses up to a global scale and an arbitrary world frame (Pi3's invariances)."""
    world_change = random_poses(torch.Generator().manual_seed(seed), scene["depth"].shape[0], 1)
    poses = world_change @ scene["camera_poses"]
    poses[..., :3, 3] *= factor
    return scene["local"] * factor, poses


def test_exact_prediction_is_minimal():
    scene = make_scene(smooth=True)
    local, poses = _similar_prediction(scene, 3.0)
    out = _loss(scene, local, poses, torch.full(scene["depth"].shape, 20.0))
    assert float(out["loss_points"]) == pytest.approx(0.0, abs=1e-5)
    assert float(out["loss_cam_t"]) == pytest.approx(0.0, abs=1e-6)
    assert float(out["loss_cam_r"]) < 3e-3  # acos is clamped at 1 - 1e-6
    assert float(out["loss_conf"]) < 1e-6  # every pixel is accurate, the logit says so
    # the normal angle is clamped at 1 degree, so a perfect prediction keeps a small floor
    noisy_local = local + 0.05 * torch.randn(local.shape, generator=torch.Generator().manual_seed(1))
    noisy = _loss(scene, noisy_local, poses)
    assert 0 < float(out["loss_normal"]) < float(noisy["loss_normal"])
    assert float(noisy["loss_points"]) > 1e-3


def test_local_point_loss_is_scale_invariant():
    scene = make_scene(seed=1)
    g = torch.Generator().manual_seed(1)
    local = scene["local"] + 0.3 * torch.randn(scene["local"].shape, generator=g)
    poses = random_poses(g, 2, 3)
    logits = torch.randn(scene["depth"].shape, generator=g)
    base = _loss(scene, local, poses, logits)
    scaled_poses = poses.clone()
    scaled_poses[..., :3, 3] *= 0.2
    scaled = _loss(scene, local * 0.2, scaled_poses, logits)
    for key in base:
        torch.testing.assert_close(scaled[key], base[key], rtol=1e-4, atol=1e-6)


def test_optimal_scale_minimises_weighted_l1():
    g = torch.Generator().manual_seed(2)
    pred = torch.randn(1, 2, 4, 4, 3, generator=g)
    gt = 2.5 * pred + 0.3 * torch.randn(pred.shape, generator=g)
    weights = torch.rand(1, 2, 4, 4, generator=g)
    valid = torch.rand(1, 2, 4, 4, generator=g) > 0.2
    s = optimal_scale(pred, gt, weights, valid)[0]

    def objective(scale):
        return float(((scale * pred - gt).abs() * weights[..., None])[valid].sum())

    for delta in (1e-3, 1e-2, 0.1):
        assert objective(s) <= objective(s + delta) + 1e-6 and objective(s) <= objective(s - delta) + 1e-6
    exact = optimal_scale(pred, 4.0 * pred, weights, valid)
    torch.testing.assert_close(exact, torch.tensor([4.0]))
    flipped = optimal_scale(pred, -4.0 * pred, weights, valid)  # negative solutions are flipped
    torch.testing.assert_close(flipped, torch.tensor([4.0]))
    assert float(weighted_median(torch.tensor([1.0, 2.0, 10.0]), torch.tensor([1.0, 1.0, 5.0]))) == 10.0


def test_camera_loss_penalises_wrong_relative_poses_only():
    scene = make_scene(seed=3)
    local, poses = _similar_prediction(scene, 1.0, seed=3)
    wrong = poses.clone()
    wrong[:, 1, :3, 3] += 0.5
    base, moved = _loss(scene, local, poses), _loss(scene, local, wrong)
    assert float(moved["loss_cam_t"]) > float(base["loss_cam_t"]) + 1e-3
    torch.testing.assert_close(moved["loss_points"], base["loss_points"])
    single = make_scene(views=1, seed=3)
    out = _loss(single, single["local"], single["camera_poses"])
    assert float(out["loss_cam"]) == 0.0


def test_conf_target_follows_point_error_and_can_be_disabled():
    scene = make_scene(seed=4)
    local, poses = _similar_prediction(scene, 1.0)
    low = _loss(scene, local, poses, torch.full(scene["depth"].shape, -20.0))
    assert float(low["loss_conf"]) > 10  # accurate pixels with a low confidence
    off = _loss(
        scene, local, poses, torch.zeros(scene["depth"].shape), config=AllToAllGeometryConfig(conf_weight=0)
    )
    assert float(off["loss_conf"]) == 0.0
    logits = conf_logits_from_conf(1 + torch.exp(torch.tensor([-3.0, 0.0, 5.0])))
    torch.testing.assert_close(logits, torch.tensor([-3.0, 0.0, 5.0]))


def test_gradients_finite_and_batch_entry_point():
    scene = make_scene(seed=5)
    local = (scene["local"] + 0.1 * torch.randn(scene["local"].shape)).requires_grad_()
    local_data = local.detach().clone()
    local_data[:, :, :2, :2] = 1.0  # degenerate quads with zero-area triangles
    local = local_data.requires_grad_()
    poses = random_poses(torch.Generator().manual_seed(5), 2, 3).requires_grad_()
    raw_conf = torch.randn(2, 3, 6, 8, 1, requires_grad=True)
    geometry = GeometryOutput(
        local,
        local,
        1 + raw_conf[..., 0].exp(),
        poses,
        torch.zeros(1),
        torch.zeros(1),
        raw={"conf": raw_conf},
    )
    out = all_to_all_geometry_loss_from_batch(geometry, scene)
    out["loss_geo"].backward()
    for tensor in (local, poses, raw_conf):
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all()
