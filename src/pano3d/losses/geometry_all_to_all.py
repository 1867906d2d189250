"""Geometric losses of the all-to-all (Pi3) backbone.

    L_geo = L_pts + normal_weight * L_normal + camera_weight * L_cam + conf_weight * L_conf

* GT: pointmaps in the first camera's frame divided by the mean distance of their valid points;
  GT poses relative to the first camera, translations divided by the same factor.
* Prediction: local points and pose translations divided by the mean distance of the valid
  predicted local points.
* L_pts: scale-invariant local points, mean over valid pixels and coordinates of
  w * |s* X_pred - X_gt| with w = 1 / (max(z_gt, 0.1 * mean_view z_gt) + 1e-6) and the optimal
  scale s* = argmin_s sum w |s X_pred - X_gt|_1 (exact weighted median, no gradient).
* L_normal: angle between predicted and GT normals of the 4 triangles of every 2x2 pixel quad,
  clamped to [1, 90] degrees, smoothed (Huber-like, beta = 3 degrees), away from GT depth edges,
  averaged over all quads and divided by 4 * max(H, W) (as Pi3's training code).
* L_cam: over all ordered pairs i != j of relative poses T_i^-1 T_j (predicted translations
  scaled by s*): translation_weight * Huber_delta(t) + geodesic rotation angle.
* L_conf: BCE-with-logits of the raw confidence logit against 1[per-pixel point error < 0.02].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from pano3d.backbones.base import GeometryOutput
from pano3d.errors import UserError
from pano3d.geometry.transforms import points_in_view_frame, se3_inverse
from pano3d.losses.config import AllToAllGeometryConfig
from pano3d.losses.gt_geometry import average_distance, gt_local_points

MIN_ANGLE, MAX_ANGLE, ANGLE_BETA = math.radians(1), math.radians(90), math.radians(3)


def weighted_median(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Minimiser of sum_i weights_i |s - values_i| over s: the weighted median of 1-D tensors."""
    order = values.argsort()
    values, weights = values[order], weights[order]
    cumulative = weights.cumsum(0)
    index = torch.searchsorted(cumulative, cumulative[-1] / 2)
    return values[index.clamp(max=values.numel() - 1)]


@torch.no_grad()
def optimal_scale(
    pred: torch.Tensor, gt: torch.Tensor, weights: torch.Tensor, valid: torch.Tensor, max_points: int = 4096
) -> torch.Tensor:
    """s* = argmin_s sum_p w_p |s * pred_p - gt_p|_1 per sequence, on at most `max_points` evenly
    spaced valid pixels; negative solutions are flipped.

    pred, gt: (B, N, H, W, 3); weights: (B, N, H, W); valid: (B, N, H, W) bool. Returns (B,).
    """
    scales = []
    for b in range(pred.shape[0]):
        p, g, w = pred[b][valid[b]], gt[b][valid[b]], weights[b][valid[b]]
        if p.shape[0] == 0:
            scales.append(pred.new_ones(()))
            continue
        pick = torch.linspace(0, p.shape[0] - 1, min(max_points, p.shape[0]), device=p.device).round().long()
        p, g = p[pick].flatten(), g[pick].flatten()
        w = w[pick, None].expand(-1, 3).flatten()
        # sum w |s p - g| = sum (w |p|) |s - g / p| over the coordinates with p != 0
        usable = p.abs() > 1e-12
        if not bool(usable.any()):
            scales.append(pred.new_ones(()))
            continue
        ratio_weights = (w * p.abs())[usable]
        scales.append(weighted_median(g[usable] / p[usable], ratio_weights).abs())
    return torch.stack(scales)


def depth_weights(gt_depth: torch.Tensor, valid: torch.Tensor, floor: float) -> torch.Tensor:
    """w = 1 / (max(z, floor * mean z of the view's valid pixels) + 1e-6), (B, N, H, W)."""
    weights = valid.to(gt_depth.dtype)
    mean_depth = (gt_depth * weights).sum((-2, -1), keepdim=True) / weights.sum((-2, -1), keepdim=True).clamp(
        min=1
    )
    return 1 / (torch.maximum(gt_depth, floor * mean_depth) + 1e-6)


def depth_edges(depth: torch.Tensor, rtol: float) -> torch.Tensor:
    """(B, N, H, W) bool: the 3x3 depth range exceeds rtol times the depth (MoGe's depth_edge)."""
    flat = depth.flatten(0, 1)[:, None]
    spread = F.max_pool2d(flat, 3, 1, 1) + F.max_pool2d(-flat, 3, 1, 1)
    return (spread[:, 0] > rtol * flat[:, 0]).view(depth.shape)


def _triangle_normals(points: torch.Tensor) -> torch.Tensor:
    """Unnormalised normals of the 4 triangles of each 2x2 quad: (..., H, W, 3) -> (4, ..., H-1, W-1, 3)."""
    top_left, top_right = points[..., :-1, :-1, :], points[..., :-1, 1:, :]
    bottom_left, bottom_right = points[..., 1:, :-1, :], points[..., 1:, 1:, :]
    corners = [  # (corner, one neighbour, other neighbour), all with the same orientation
        (bottom_right, top_right, bottom_left),
        (top_right, top_left, bottom_right),
        (top_left, bottom_left, top_right),
        (bottom_left, bottom_right, top_left),
    ]
    return torch.stack([torch.cross(a - c, b - c, dim=-1) for c, a, b in corners])


def _quad_masks(valid: torch.Tensor) -> torch.Tensor:
    """Validity of the 4 triangles (each needs its 3 pixels): (..., H, W) -> (4, ..., H-1, W-1)."""
    tl, tr, bl, br = valid[..., :-1, :-1], valid[..., :-1, 1:], valid[..., 1:, :-1], valid[..., 1:, 1:]
    return torch.stack([br & tr & bl, tr & tl & br, tl & bl & tr, bl & br & tl])


def normal_loss(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor, edge_rtol: float) -> torch.Tensor:
    """pred, gt (B, N, H, W, 3) local points (pred already scale-aligned); valid (B, N, H, W)."""
    valid = valid & ~depth_edges(gt[..., 2], edge_rtol)
    pred_normals, gt_normals = _triangle_normals(pred), _triangle_normals(gt)
    angle = torch.atan2(
        torch.cross(pred_normals, gt_normals, dim=-1).norm(dim=-1) + 1e-12,
        (pred_normals * gt_normals).sum(-1),
    )
    angle = angle.clamp(MIN_ANGLE, MAX_ANGLE)
    smooth = torch.where(angle < ANGLE_BETA, 0.5 * angle.square() / ANGLE_BETA, angle - 0.5 * ANGLE_BETA)
    per_quad = (smooth * _quad_masks(valid)).sum(0)
    return per_quad.mean() / (4 * max(pred.shape[-3:-1]))


def rotation_angle(pred: torch.Tensor, gt: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Geodesic angle (radians) between (..., 3, 3) rotations."""
    trace = torch.diagonal(pred.transpose(-1, -2) @ gt, dim1=-2, dim2=-1).sum(-1)
    return torch.acos(((trace - 1) / 2).clamp(-1 + eps, 1 - eps))


def scale_translations(poses: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """(B, N, 4, 4) poses with their translations multiplied by a per-sequence factor (B,)."""
    column = torch.ones_like(poses[..., :, 3:])
    column[..., :3, :] = factor[:, None, None, None]
    return torch.cat([poses[..., :, :3], poses[..., :, 3:] * column], dim=-1)


def camera_loss(
    pred_poses: torch.Tensor, gt_poses: torch.Tensor, scale: torch.Tensor, delta: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(translation Huber, rotation angle) over all ordered view pairs. Poses (B, N, 4, 4) c2w."""
    num_views = pred_poses.shape[1]
    if num_views < 2:
        zero = pred_poses.sum() * 0
        return zero, zero
    scaled = scale_translations(pred_poses, scale)
    pairs = ~torch.eye(num_views, dtype=torch.bool, device=pred_poses.device)
    pred_relative = (se3_inverse(scaled)[:, :, None] @ scaled[:, None])[:, pairs]
    gt_relative = (se3_inverse(gt_poses)[:, :, None] @ gt_poses[:, None])[:, pairs]
    translation = F.huber_loss(pred_relative[..., :3, 3], gt_relative[..., :3, 3], delta=delta)
    rotation = rotation_angle(pred_relative[..., :3, :3], gt_relative[..., :3, :3]).mean()
    return translation, rotation


def conf_logits_from_conf(conf: torch.Tensor) -> torch.Tensor:
    """Raw Pi3 confidence logit log(conf - 1) from the exposed conf = 1 + exp(logit)."""
    return torch.log((conf - 1).clamp(min=torch.finfo(conf.dtype).tiny))


def all_to_all_geometry_loss(
    local_points: torch.Tensor,
    camera_poses: torch.Tensor,
    conf_logits: torch.Tensor | None,
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    gt_camera_poses: torch.Tensor,
    view_valid: torch.Tensor | None = None,
    config: AllToAllGeometryConfig | None = None,
) -> dict[str, torch.Tensor]:
    """Pi3 losses of a batch.

    local_points: (B, N, H, W, 3) predicted camera-frame pointmaps; camera_poses: (B, N, 4, 4)
    predicted c2w; conf_logits: (B, N, H, W) raw logits, or None to skip the confidence loss.
    depth (B, N, H, W) metres (0 = invalid), intrinsics (B, N, 3, 3), gt_camera_poses (B, N, 4, 4)
    c2w; view_valid: optional (B, N) bool.
    Returns `loss_geo` and its terms `loss_points`, `loss_normal`, `loss_cam_t`, `loss_cam_r`,
    `loss_cam`, `loss_conf`.
    """
    c = config or AllToAllGeometryConfig()
    if local_points.shape[:-1] != depth.shape or camera_poses.shape != gt_camera_poses.shape:
        raise UserError(
            f"geometry shapes disagree: local_points {tuple(local_points.shape)}, depth "
            f"{tuple(depth.shape)}, poses {tuple(camera_poses.shape)} vs GT {tuple(gt_camera_poses.shape)}"
        )
    local_points, camera_poses = local_points.float(), camera_poses.float()
    with torch.no_grad():
        valid, gt_local = gt_local_points(depth, intrinsics, view_valid)
        gt_poses = se3_inverse(gt_camera_poses[:, :1].float()) @ gt_camera_poses.float()
        gt_scale = average_distance(points_in_view_frame(gt_local, gt_camera_poses.float()), valid)
        gt_local = gt_local / gt_scale[:, None, None, None, None]
        gt_poses = scale_translations(gt_poses, 1 / gt_scale)
        weights = depth_weights(gt_local[..., 2], valid, c.depth_weight_floor)

    pred_scale = average_distance(local_points, valid)
    local_points = local_points / pred_scale[:, None, None, None, None]
    pred_poses = scale_translations(camera_poses, 1 / pred_scale)
    scale = optimal_scale(local_points, gt_local, weights, valid, c.align_num_points)
    aligned = local_points * scale[:, None, None, None, None]

    point_error = (aligned - gt_local).abs() * weights[..., None]  # (B, N, H, W, 3)
    zero = aligned.sum() * 0
    loss_points = point_error[valid].mean() if bool(valid.any()) else zero
    loss_normal = normal_loss(aligned, gt_local, valid, c.edge_rtol) if c.normal_weight > 0 else zero
    loss_t, loss_r = camera_loss(pred_poses, gt_poses, scale, c.huber_delta)
    loss_cam = c.translation_weight * loss_t + loss_r
    if conf_logits is not None and c.conf_weight > 0 and bool(valid.any()):
        confident = (point_error.detach().mean(-1) < c.conf_error_threshold).float()
        loss_conf = F.binary_cross_entropy_with_logits(conf_logits.float()[valid], confident[valid])
    else:
        loss_conf = zero
    total = (
        loss_points + c.normal_weight * loss_normal + c.camera_weight * loss_cam + c.conf_weight * loss_conf
    )
    return {
        "loss_geo": total,
        "loss_points": loss_points,
        "loss_normal": loss_normal,
        "loss_cam_t": loss_t,
        "loss_cam_r": loss_r,
        "loss_cam": loss_cam,
        "loss_conf": loss_conf,
    }


def all_to_all_geometry_loss_from_batch(
    geometry: GeometryOutput,
    batch: dict,
    config: AllToAllGeometryConfig | None = None,
    view_valid: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """`all_to_all_geometry_loss` on a backbone output and a collated batch. The raw confidence logit
    is read from `geometry.raw["conf"]` when the backbone exposes it, else recovered as log(conf - 1)."""
    if geometry.camera_poses is None:
        raise UserError(
            "the all-to-all geometry loss needs predicted camera_poses; the backbone returned None"
        )
    raw = geometry.raw
    if isinstance(raw, dict) and "conf" in raw:
        conf_logits = raw["conf"][..., 0] if raw["conf"].dim() == 5 else raw["conf"]
    else:
        conf_logits = conf_logits_from_conf(geometry.conf)
    return all_to_all_geometry_loss(
        geometry.local_points,
        geometry.camera_poses,
        conf_logits,
        batch["depth"],
        batch["intrinsics"],
        batch["camera_poses"],
        view_valid=view_valid,
        config=config,
    )
