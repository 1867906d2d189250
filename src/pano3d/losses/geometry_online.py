"""Geometric loss of the online (MUSt3R) backbone: confidence-weighted pointmap regression.

MUSt3R trains with ConfLoss(Regr3D(L21, norm_mode='?avg_dis', loss_in_log), alpha=0.2), applied to
the global pointmaps (GT in the reference camera's frame) and to the local pointmaps (GT in each
camera's frame), both weighted by the same confidence:

    l_p    = || f(X_p / z_pred) - f(X^gt_p / z_gt) ||_2,      f = log-norm (or identity)
    L_term = mean_{valid p} ( C_p * l_p - alpha * log C_p ),   L_geo = L_global + L_local

(`alpha_mode: median` replaces alpha by alpha * median_p(l_p), without gradient; with
`min_reference_overlap` > 0 the views that share less than that with the reference view leave
L_global: see `OnlineGeometryConfig`.)

z_gt is the mean distance of the valid GT global points over all views of a sequence; z_pred is the
same statistic of the predicted global points (or z_gt when `metric_scale`). The local pointmaps
use the same factors as the global ones.
"""

from __future__ import annotations

import torch

from pano3d.backbones.base import GeometryOutput
from pano3d.errors import UserError
from pano3d.geometry.transforms import points_in_view_frame
from pano3d.losses.config import OnlineGeometryConfig
from pano3d.losses.gt_geometry import average_distance, gt_local_points, log_norm
from pano3d.losses.two_phase import view_overlap


def _confidence_weighted(
    distance: torch.Tensor,
    conf: torch.Tensor,
    valid: torch.Tensor,
    alpha: float,
    alpha_mode: str = "absolute",
):
    if not bool(valid.any()):
        return (distance * conf).sum() * 0  # keeps the graph connected with no valid pixel
    distance, conf = distance[valid], conf[valid]
    if alpha_mode == "median":
        alpha = alpha * distance.detach().median()
    return (distance * conf - alpha * torch.log(conf)).mean()


def _sees_reference(
    depth: torch.Tensor, intrinsics: torch.Tensor, camera_poses: torch.Tensor, reference: int, config
) -> torch.Tensor:
    """(B, N, 1, 1) bool: the view shares at least `min_reference_overlap` with the reference view."""
    with torch.no_grad():
        overlap = torch.stack([
            view_overlap(depth[b].float().nan_to_num(0.0), intrinsics[b], camera_poses[b],
                         torch.tensor([reference]))
            for b in range(depth.shape[0])
        ])  # fmt: skip
    return (overlap >= config.min_reference_overlap)[:, :, None, None]


def online_geometry_loss(
    points: torch.Tensor,
    local_points: torch.Tensor,
    conf: torch.Tensor,
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    camera_poses: torch.Tensor,
    view_valid: torch.Tensor | None = None,
    config: OnlineGeometryConfig | None = None,
    reference_view: int = 0,
) -> dict[str, torch.Tensor]:
    """MUSt3R loss of a batch.

    points:        (B, N, H, W, 3) predicted global pointmaps, in the reference camera's frame.
    local_points:  (B, N, H, W, 3) predicted pointmaps in each camera's frame.
    conf:          (B, N, H, W) confidence >= 1.
    depth:         (B, N, H, W) GT depth in metres, 0 = invalid.
    intrinsics:    (B, N, 3, 3); camera_poses: (B, N, 4, 4) GT camera-to-world (OpenCV).
    view_valid:    optional (B, N) bool, False for views that must not contribute.
    reference_view: index of the view whose camera frame the global pointmaps are expressed in.
    Returns `loss_geo` (= `loss_global` + `loss_local`) and the two terms.
    """
    config = config or OnlineGeometryConfig()
    if points.shape != local_points.shape or points.shape[:-1] != depth.shape or conf.shape != depth.shape:
        raise UserError(
            f"geometry shapes disagree: points {tuple(points.shape)}, local_points "
            f"{tuple(local_points.shape)}, conf {tuple(conf.shape)}, depth {tuple(depth.shape)}"
        )
    points, local_points, conf = points.float(), local_points.float(), conf.float()
    with torch.no_grad():
        valid, gt_local = gt_local_points(depth, intrinsics, view_valid)
        gt_global = points_in_view_frame(gt_local, camera_poses.float(), reference_view)
        gt_scale = average_distance(gt_global, valid)[:, None, None, None, None]
        gt_global, gt_local = gt_global / gt_scale, gt_local / gt_scale
    if config.metric_scale:
        pred_scale = gt_scale
    else:
        pred_scale = average_distance(points, valid)[:, None, None, None, None]
    pred_global, pred_local = points / pred_scale, local_points / pred_scale
    if config.loss_in_log:
        pred_global, pred_local = log_norm(pred_global), log_norm(pred_local)
        gt_global, gt_local = log_norm(gt_global), log_norm(gt_local)
    alpha, mode = config.alpha, config.alpha_mode
    global_valid = valid
    if config.min_reference_overlap > 0:
        global_valid = valid & _sees_reference(depth, intrinsics, camera_poses, reference_view, config)
    global_error = (pred_global - gt_global).norm(dim=-1)
    loss_global = _confidence_weighted(global_error, conf, global_valid, alpha, mode)
    loss_local = _confidence_weighted((pred_local - gt_local).norm(dim=-1), conf, valid, alpha, mode)
    return {"loss_geo": loss_global + loss_local, "loss_global": loss_global, "loss_local": loss_local}


def online_geometry_loss_from_batch(
    geometry: GeometryOutput,
    batch: dict,
    config: OnlineGeometryConfig | None = None,
    view_valid: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """`online_geometry_loss` on a backbone output and a collated batch (`depth`, `intrinsics`,
    `camera_poses`)."""
    return online_geometry_loss(
        geometry.points,
        geometry.local_points,
        geometry.conf,
        batch["depth"],
        batch["intrinsics"],
        batch["camera_poses"],
        view_valid=view_valid,
        config=config,
    )
