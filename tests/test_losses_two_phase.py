"""Two-phase supervision: update-view sampling, overlap masking, one matching for both phases."""

from __future__ import annotations

import itertools
import math

import torch

from pano3d.backbones.base import GeometryOutput
from pano3d.losses import LossConfig, online_geometry_loss_from_batch, total_loss
from pano3d.losses.config import SetCriterionConfig, TwoPhaseConfig
from pano3d.losses.matcher import HungarianMatcher
from pano3d.losses.set_criterion import SetCriterion
from pano3d.losses.targets import Targets, build_targets
from pano3d.losses.two_phase import (
    TwoPhasePlan,
    combine_phase_geometry,
    combine_phase_predictions,
    concat_targets,
    concat_update_render,
    plan_two_phase,
    sample_update_views,
    two_phase_geometry_batch,
    two_phase_targets,
    view_overlap,
)
from support.losses_geometry_scene import make_scene

NUM_CLASSES = 3
SIZE = 8


def test_update_views_are_seeded_sorted_distinct_and_keep_the_reference():
    a = sample_update_views(15, 5, torch.Generator().manual_seed(3))
    b = sample_update_views(15, 5, torch.Generator().manual_seed(3))
    assert a.tolist() == b.tolist() and a[0] == 0 and len(set(a.tolist())) == 5
    assert a.tolist() == sorted(a.tolist())
    assert sample_update_views(3, 10).tolist() == [0, 1, 2]
    free = {
        tuple(sample_update_views(6, 2, torch.Generator().manual_seed(s), False).tolist()) for s in range(20)
    }
    assert any(0 not in pair for pair in free)


def _cameras() -> dict:
    """View 0: looks at a wall 2 m ahead. View 1: shifted 10 cm. View 2: looks the other way.
    View 3: same pose as view 0 but sees a surface 4 m away (inconsistent with view 0's depth)."""
    poses = torch.eye(4).repeat(4, 1, 1)
    poses[1, 0, 3] = 0.1
    poses[2, :3, :3] = torch.tensor([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]])
    depth = torch.full((4, 16, 16), 2.0)
    depth[3] = 4.0
    intrinsics = torch.tensor([[16.0, 0, 8], [0, 16.0, 8], [0, 0, 1]]).expand(4, 3, 3)
    return {"depth": depth, "intrinsics": intrinsics, "camera_poses": poses}


def test_overlap_from_gt_geometry():
    cams = _cameras()
    overlap = view_overlap(cams["depth"], cams["intrinsics"], cams["camera_poses"], torch.tensor([0]), 0.1, 1)
    assert overlap[0] == 1.0
    assert overlap[1] > 0.9  # 0.1 m shift at 2 m: almost all of view 1 is inside view 0
    assert overlap[2] == 0.0  # behind the update camera
    assert overlap[3] == 0.0  # in view 0's frustum, but hidden behind the wall view 0 sees
    batch = {k: v[None] for k, v in cams.items()}
    plan = plan_two_phase(batch, TwoPhaseConfig(num_update_views=1, overlap_pixel_stride=2))
    assert plan.update_views.tolist() == [0]
    assert plan.view_valid.tolist() == [[True, True, True, False, False]]  # [update 0] + render 0..3
    geometry = two_phase_geometry_batch(batch, plan)
    assert geometry["depth"].shape == (1, 5, 16, 16)
    torch.testing.assert_close(geometry["camera_poses"][:, 0], batch["camera_poses"][:, 0])


def test_concatenated_targets_follow_the_view_layout_and_masking():
    semantic = torch.zeros(3, SIZE, SIZE, dtype=torch.int64)
    instance = torch.zeros(3, SIZE, SIZE, dtype=torch.int64)
    semantic[2, :2, :2], instance[2, :2, :2] = 1, 9  # instance 9 only in view 2
    targets = build_targets(semantic, instance, [False, True, True])
    update_views = torch.tensor([0, 2])
    view_valid = torch.tensor([True, True, True, True, False])  # render view 2 masked
    out = concat_targets(targets, update_views, view_valid)
    assert out.masks.shape == (2, 5, SIZE, SIZE)
    torch.testing.assert_close(out.masks[:, 1], targets.masks[:, 2])  # update slot 1 = view 2
    assert not out.valid[4].any() and out.labels.tolist() == [1, 0]
    dropped = concat_targets(targets, torch.tensor([0]), torch.tensor([True, True, True, False]))
    assert dropped.labels.tolist() == [0]  # instance 9 visible only in a masked view
    x = torch.arange(6).view(1, 3, 2)
    assert concat_update_render(x, update_views).tolist() == [[[0, 1], [4, 5], [0, 1], [2, 3], [4, 5]]]
    batch = {"semantic": semantic[None], "instance": instance[None], "thing_classes": [False, True, True]}
    plan = TwoPhasePlan(update_views, view_valid[None], torch.ones(1, 3))
    plan_targets = two_phase_targets(batch, plan)
    assert plan_targets[0].masks.shape == (2, 5, SIZE, SIZE)


def _two_halves() -> Targets:
    """Targets A (left half) and B (right half) in both of 2 views."""
    left = torch.zeros(2, SIZE, SIZE, dtype=torch.bool)
    left[:, :, : SIZE // 2] = True
    return Targets(
        torch.tensor([0, 1]), torch.stack([left, ~left]), torch.ones(2, SIZE, SIZE, dtype=torch.bool)
    )


def _masks_for(order: list[int], targets: Targets, views: torch.Tensor, strength: float) -> torch.Tensor:
    """(1, K=2, len(views), SIZE, SIZE) logits where query q predicts target order[q]."""
    masks = targets.masks[:, views].float() * 2 - 1
    return torch.stack([masks[order[q]] for q in range(2)])[None] * strength


def test_joint_matching_gives_one_identity_where_per_phase_matching_disagrees():
    targets = _two_halves()
    update_views = torch.tensor([0])
    update_masks = _masks_for([0, 1], targets, update_views, 20.0)  # q0 -> A, q1 -> B, confident
    render_masks = _masks_for([1, 0], targets, torch.arange(2), 2.0)  # q0 -> B, q1 -> A, unsure
    class_logits = torch.zeros(1, 2, NUM_CLASSES + 1)
    matcher = HungarianMatcher(num_points=512)
    update_targets = Targets(targets.labels, targets.masks[:, update_views], targets.valid[update_views])
    ((uq, ut),) = matcher(class_logits, update_masks, [update_targets])
    ((rq, rt),) = matcher(class_logits, render_masks, [targets])
    per_phase_update = dict(zip(ut.tolist(), uq.tolist()))
    per_phase_render = dict(zip(rt.tolist(), rq.tolist()))
    assert per_phase_update != per_phase_render  # separate matchings disagree on the identities

    ((class_joint, masks_joint),) = combine_phase_predictions(
        [(class_logits, update_masks)], [(class_logits, render_masks)]
    )
    joint_targets = concat_targets(targets, update_views, torch.ones(3, dtype=torch.bool))
    generator = torch.Generator().manual_seed(0)
    ((jq, jt),) = matcher(class_joint, masks_joint, [joint_targets], generator=generator)
    assert dict(zip(jt.tolist(), jq.tolist())) == per_phase_update  # the confident phase wins, for both
    cost = matcher.cost_matrix(
        class_joint[0], masks_joint[0], joint_targets, torch.Generator().manual_seed(0)
    )
    best = min(sum(float(cost[p[m], m]) for m in range(2)) for p in itertools.permutations(range(2)))
    assert math.isclose(float(cost[jq, jt].sum()), best, abs_tol=1e-5)


def test_swapped_identities_across_phases_are_penalised():
    # A fills view 0 and B fills view 1 (no boundary inside a view: a perfect prediction costs 0);
    # both views are update views, so each target appears in both phases
    masks = torch.eye(2, dtype=torch.bool)[:, :, None, None].expand(2, 2, SIZE, SIZE)
    targets = Targets(torch.tensor([0, 1]), masks, torch.ones(2, SIZE, SIZE, dtype=torch.bool))
    update_views = torch.tensor([0, 1])
    joint_targets = concat_targets(targets, update_views, torch.ones(4, dtype=torch.bool))
    class_logits = torch.full((1, 2, NUM_CLASSES + 1), -20.0)
    class_logits[0, 0, 0] = class_logits[0, 1, 1] = 20.0  # q0 says class of A, q1 class of B
    update = (class_logits, _masks_for([0, 1], targets, update_views, 20.0))
    consistent = (class_logits, _masks_for([0, 1], targets, torch.arange(2), 20.0))
    swapped = (class_logits.flip(1), _masks_for([1, 0], targets, torch.arange(2), 20.0))  # perfect, other ids
    criterion = SetCriterion(NUM_CLASSES, SetCriterionConfig(num_points=256, match_num_points=256))
    good = criterion(combine_phase_predictions([update], [consistent]), [joint_targets])
    bad = criterion(combine_phase_predictions([update], [swapped]), [joint_targets])
    assert float(good.total) < 1e-3
    assert float(bad.total) > 1.0


def test_phase_geometry_concatenates_views():
    def geometry(views: int, poses: bool) -> GeometryOutput:
        return GeometryOutput(
            points=torch.full((1, views, 2, 2, 3), float(views)),
            local_points=torch.zeros(1, views, 2, 2, 3),
            conf=torch.ones(1, views, 2, 2),
            camera_poses=torch.eye(4).expand(1, views, 4, 4) if poses else None,
            enc_features=torch.zeros(1, views, 1, 1, 4),
            dec_features=torch.zeros(1, views, 1, 1, 4),
            raw={"conf": torch.zeros(1)},
        )

    out = combine_phase_geometry(geometry(2, True), geometry(5, False))
    assert out.points.shape == (1, 7, 2, 2, 3) and out.conf.shape == (1, 7, 2, 2)
    assert out.points[0, :2].eq(2).all() and out.points[0, 2:].eq(5).all()
    assert out.camera_poses is None and out.raw is None


def test_end_to_end_two_phase_step_has_finite_gradients():
    scene = make_scene(batch=1, views=4, height=8, width=8, seed=7)
    g = torch.Generator().manual_seed(7)
    batch = {
        **{k: scene[k] for k in ("depth", "intrinsics", "camera_poses")},
        "semantic": torch.randint(-1, NUM_CLASSES, (1, 4, 8, 8), generator=g),
        "instance": torch.randint(0, 3, (1, 4, 8, 8), generator=g),
        "thing_classes": [False, True, True],
    }
    cfg = LossConfig()
    cfg.two_phase.num_update_views = 2
    cfg.two_phase.overlap_pixel_stride = 1
    cfg.set_criterion.num_points = cfg.set_criterion.match_num_points = 128
    plan = plan_two_phase(batch, cfg.two_phase, g)
    k = plan.update_views.numel()
    update_layers = [(torch.randn(1, 5, NUM_CLASSES + 1), torch.randn(1, 5, k, 4, 4)) for _ in range(2)]
    render_layers = [(torch.randn(1, 5, NUM_CLASSES + 1), torch.randn(1, 5, 4, 4, 4)) for _ in range(2)]
    for cls, masks in update_layers + render_layers:
        cls.requires_grad_()
        masks.requires_grad_()
    sem = SetCriterion(NUM_CLASSES, cfg.set_criterion)(
        combine_phase_predictions(update_layers, render_layers), two_phase_targets(batch, plan), g
    )
    points = concat_update_render(scene["global"], plan.update_views).clone().requires_grad_()
    local = concat_update_render(scene["local"], plan.update_views).clone().requires_grad_()
    geometry = GeometryOutput(points, local, torch.ones(1, k + 4, 8, 8), None, torch.zeros(1), torch.zeros(1))
    geo = online_geometry_loss_from_batch(
        geometry, two_phase_geometry_batch(batch, plan), cfg.online, plan.view_valid
    )
    loss = total_loss(geo["loss_geo"], sem.total, cfg.lambda_geo)
    loss.backward()
    assert torch.isfinite(loss)
    for tensor in [points, local] + [t for layer in update_layers + render_layers for t in layer]:
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all()
