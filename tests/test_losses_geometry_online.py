"""MUSt3R confidence-weighted regression loss."""

from __future__ import annotations

import math

import pytest
import torch

from pano3d.backbones.base import GeometryOutput
from pano3d.errors import UserError
from pano3d.geometry.transforms import points_in_view_frame
from pano3d.losses.config import OnlineGeometryConfig
from pano3d.losses.geometry_online import online_geometry_loss, online_geometry_loss_from_batch
from support.losses_geometry_scene import make_scene


def _loss(scene, points, local, conf, **kwargs):
    return online_geometry_loss(
        points, local, conf, scene["depth"], scene["intrinsics"], scene["camera_poses"], **kwargs
    )


def test_exact_prediction_leaves_only_the_confidence_regulariser():
    scene = make_scene()
    ones = torch.ones(scene["depth"].shape)
    out = _loss(scene, scene["global"], scene["local"], ones)
    assert float(out["loss_geo"]) == pytest.approx(0.0, abs=1e-5)
    out = _loss(scene, scene["global"], scene["local"], 2 * ones)
    assert float(out["loss_global"]) == pytest.approx(-0.2 * math.log(2), abs=1e-5)
    assert float(out["loss_geo"]) == pytest.approx(-0.4 * math.log(2), abs=1e-5)


def test_matches_a_direct_computation():
    scene = make_scene(seed=1)
    g = torch.Generator().manual_seed(1)
    points = scene["global"] + 0.3 * torch.randn(scene["global"].shape, generator=g)
    local = scene["local"] + 0.3 * torch.randn(scene["local"].shape, generator=g)
    conf = 1 + torch.rand(scene["depth"].shape, generator=g) * 3
    out = _loss(scene, points, local, conf, config=OnlineGeometryConfig(loss_in_log=False))
    valid = scene["depth"] > 0
    expected = 0.0
    for pred, gt in ((points, scene["global"]), (local, scene["local"])):
        terms = []
        for b in range(2):
            gt_scale = scene["global"][b][valid[b]].norm(dim=-1).mean()
            pred_scale = points[b][valid[b]].norm(dim=-1).mean()
            distance = (pred[b] / pred_scale - gt[b] / gt_scale).norm(dim=-1)
            terms.append((distance * conf[b] - 0.2 * conf[b].log())[valid[b]])
        expected = expected + torch.cat(terms).mean()
    torch.testing.assert_close(out["loss_geo"], expected)


def test_invariant_to_prediction_scale_unless_metric():
    scene = make_scene(seed=2)
    g = torch.Generator().manual_seed(2)
    points = scene["global"] + 0.2 * torch.randn(scene["global"].shape, generator=g)
    local = scene["local"] + 0.2 * torch.randn(scene["local"].shape, generator=g)
    conf = 1 + torch.rand(scene["depth"].shape, generator=g)
    base = _loss(scene, points, local, conf)["loss_geo"]
    for factor in (0.1, 7.0):
        torch.testing.assert_close(_loss(scene, points * factor, local * factor, conf)["loss_geo"], base)
    metric = OnlineGeometryConfig(metric_scale=True)
    exact = _loss(scene, scene["global"], scene["local"], torch.ones_like(conf), config=metric)["loss_geo"]
    assert float(exact) == pytest.approx(0.0, abs=1e-5)
    scaled = _loss(scene, 3 * scene["global"], 3 * scene["local"], torch.ones_like(conf), config=metric)
    assert float(scaled["loss_geo"]) > 0.1


def test_invalid_pixels_and_masked_views_do_not_contribute():
    scene = make_scene(seed=3)
    conf = torch.ones(scene["depth"].shape)
    points, local = scene["global"].clone(), scene["local"].clone()
    invalid = scene["depth"] == 0
    points[invalid] = 1e3
    local[invalid] = -1e3
    assert float(_loss(scene, points, local, conf)["loss_geo"]) == pytest.approx(0.0, abs=1e-5)
    points[:, 2] += 5.0  # view 2 is wrong, but masked
    view_valid = torch.tensor([[True, True, False]] * 2)
    assert float(_loss(scene, points, local, conf, view_valid=view_valid)["loss_geo"]) == pytest.approx(
        0.0, abs=1e-5
    )


def test_gradients_finite_and_batch_entry_point():
    scene = make_scene(seed=4)
    points = scene["global"].clone().requires_grad_()
    local = torch.zeros_like(scene["local"], requires_grad=True)  # degenerate prediction (|x| = 0)
    conf = (1 + torch.rand(scene["depth"].shape)).requires_grad_()
    geometry = GeometryOutput(points, local, conf, None, torch.zeros(1), torch.zeros(1))
    out = online_geometry_loss_from_batch(geometry, scene)
    out["loss_geo"].backward()
    for tensor in (points, local, conf):
        assert torch.isfinite(tensor.grad).all()
    with pytest.raises(UserError, match="shapes disagree"):
        _loss(scene, points[:, :2], local, conf)


def test_median_alpha_puts_the_optimal_confidence_at_alpha_median_over_error():
    from pano3d.losses.geometry_online import _confidence_weighted

    g = torch.Generator().manual_seed(3)
    distance = 0.5 + 3 * torch.rand(200, generator=g)  # every error far above alpha = 0.2
    valid = torch.ones(200, dtype=torch.bool)
    # argmin over C >= 1 of C l - a log C is max(1, a / l): with a = 1 x median, the better half
    optimum = torch.clamp(distance.median() / distance, min=1.0)
    assert 90 <= int((optimum > 1).sum()) <= 110
    for mode, alpha, best in (("median", 1.0, optimum), ("absolute", 0.2, torch.ones(200))):
        at_best = _confidence_weighted(distance, best, valid, alpha, mode)
        for factor in (0.98, 1.02):
            moved = torch.clamp(best * factor, min=1.0)
            assert float(_confidence_weighted(distance, moved, valid, alpha, mode)) >= float(at_best) - 1e-7
    # the median is a constant of the step: no gradient flows through it into the errors
    d = distance.clone().requires_grad_(True)
    _confidence_weighted(d, optimum, valid, 1.0, "median").backward()
    assert torch.allclose(d.grad, optimum / 200)


def test_alpha_mode_is_validated():
    with pytest.raises(UserError, match="alpha_mode"):
        OnlineGeometryConfig(alpha_mode="mean").validate()


def _scene_with_a_view_facing_away() -> dict:
    """Views 0 and 1 share one camera; view 2 turns 180 degrees about y (sees nothing of view 0)."""
    scene = make_scene(batch=1, views=3, height=12, width=16, smooth=True)
    poses = scene["camera_poses"].clone()
    poses[0, 1] = poses[0, 0]
    turn = torch.diag(torch.tensor([-1.0, 1.0, -1.0, 1.0]))
    poses[0, 2] = poses[0, 0] @ turn
    scene["camera_poses"] = poses
    scene["global"] = points_in_view_frame(scene["local"], poses, 0)
    return scene


def test_views_without_overlap_leave_only_the_global_term():
    scene = _scene_with_a_view_facing_away()
    wrong = scene["global"].clone()
    # view 2's global points rotated about the reference origin: wrong pose, same point norms (so
    # the prediction's normalisation factor is unchanged)
    quarter = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    wrong[0, 2] = wrong[0, 2] @ quarter.T
    ones = torch.ones(scene["depth"].shape)
    keep_all = _loss(scene, wrong, scene["local"], ones)
    assert float(keep_all["loss_global"]) > 0.05
    cfg = OnlineGeometryConfig(min_reference_overlap=0.05)
    masked = _loss(scene, wrong, scene["local"], ones, config=cfg)
    assert float(masked["loss_global"]) == pytest.approx(0.0, abs=1e-5)
    # the local term keeps every view: a wrong local pointmap of view 2 still costs
    bad_local = scene["local"].clone()
    bad_local[0, 2] *= 1.5
    assert float(_loss(scene, scene["global"], bad_local, ones, config=cfg)["loss_local"]) > 0.01


def test_min_reference_overlap_is_validated():
    with pytest.raises(UserError, match="min_reference_overlap"):
        OnlineGeometryConfig(min_reference_overlap=1.5).validate()
