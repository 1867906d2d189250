"""Pinhole cameras from pointmaps (torch, batched); rigid transforms are in `geometry.transforms`.

Conventions: OpenCV camera axes (x right, y down, z forward); poses are 4x4 camera-to-world;
pixel (u, v) = (column, row) with integer pixel coordinates (no +0.5 centre offset), principal
point (W/2, H/2) unless given, one shared focal fx = fy.

* `estimate_focal`: DUSt3R's Weiszfeld estimator: focal = argmin_f sum |p - f * (x, y) / z| over
  the pixels p (centred on the principal point), closed-form L2 start, 10 reweighted iterations.
* `rigid_registration`: confidence-weighted Procrustes / Kabsch without scale (SVD with the
  reflection guard), the same solution as `roma.rigid_points_registration(compute_scaling=False)`.

Degenerate input never raises. Points with a non-finite coordinate or a non-finite / negative
weight are ignored. When nothing usable is left (or the solution is not finite):
`estimate_focal` returns the 60-degree-field-of-view focal `max(H, W) / (2 tan 30deg)`;
`rigid_registration` returns the identity rotation (with the weighted-centroid translation when
that is finite, else zero). `degenerate` masks say where a fallback was used.
"""

from __future__ import annotations

import math

import torch

from pano3d.geometry.transforms import depth_to_local_points

DEFAULT_FOV_DEG = 60.0


def default_focal(height: int, width: int) -> float:
    """Focal (pixels) of a camera with a 60-degree field of view along its longer side."""
    return max(height, width) / (2.0 * math.tan(math.radians(DEFAULT_FOV_DEG) / 2.0))


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(H, W, 2) integer pixel coordinates (u, v) = (column, row)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack((u, v), dim=-1)


def estimate_focal(
    local_points: torch.Tensor,
    principal_point: torch.Tensor | None = None,
    iterations: int = 10,
    min_focal: float = 0.0,
    max_focal: float = math.inf,
    return_degenerate: bool = False,
):
    """Shared focal per pointmap by Weiszfeld IRLS (DUSt3R `estimate_focal_knowing_depth`).

    local_points:    (..., H, W, 3) points in each camera's frame.
    principal_point: (..., 2) or (2,) in pixels (u, v); default (W/2, H/2).
    min_focal / max_focal: clip range in units of the 60-degree focal (DUSt3R's defaults: 0, inf).
    Returns focal (...,) [and degenerate (...,) bool when `return_degenerate`].
    """
    *batch, H, W, three = local_points.shape
    if three != 3:
        raise ValueError(f"local_points must end with 3 coordinates, got shape {tuple(local_points.shape)}")
    pts = local_points.float().reshape(-1, H * W, 3)
    if principal_point is None:
        pp = torch.tensor((W / 2.0, H / 2.0), device=pts.device).expand(pts.shape[0], 2)
    else:
        pp = principal_point.float().to(pts.device).expand(*batch, 2).reshape(-1, 2)
    pixels = pixel_grid(H, W, device=pts.device).view(1, -1, 2) - pp.view(-1, 1, 2)
    finite = torch.isfinite(pts).all(dim=-1)
    xy_over_z = (pts[..., :2] / pts[..., 2:3]).nan_to_num(nan=0.0, posinf=0.0, neginf=0.0)
    xy_over_z = torch.where(finite[..., None], xy_over_z, torch.zeros_like(xy_over_z))
    dot_xy_px = (xy_over_z * pixels).sum(dim=-1)
    dot_xy_xy = xy_over_z.square().sum(dim=-1)
    focal = dot_xy_px.mean(dim=1) / dot_xy_xy.mean(dim=1)
    for _ in range(iterations):
        distance = (pixels - focal.view(-1, 1, 1) * xy_over_z).norm(dim=-1)
        weight = distance.clip(min=1e-8).reciprocal()
        focal = (weight * dot_xy_px).mean(dim=1) / (weight * dot_xy_xy).mean(dim=1)
    base = default_focal(H, W)
    focal = focal.clip(min=min_focal * base, max=max_focal * base)
    degenerate = ~torch.isfinite(focal)
    focal = torch.where(degenerate, torch.full_like(focal, base), focal)
    focal = focal.reshape(batch)
    if return_degenerate:
        return focal, degenerate.reshape(batch)
    return focal


def _special_procrustes(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> the rotation closest to m in Frobenius norm (SVD with det correction)."""
    u, _, vh = torch.linalg.svd(m)
    det = torch.det(u @ vh)
    diag = torch.ones_like(m[..., 0])
    diag[..., -1] = torch.where(det < 0, -1.0, 1.0)
    return (u * diag[..., None, :]) @ vh


def rigid_registration(
    source: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
    return_degenerate: bool = False,
):
    """Weighted rigid fit target ~ R @ source + t (no scale).

    source, target: (..., P, 3); weights: (..., P) >= 0 or None (uniform).
    Returns R (..., 3, 3), t (..., 3) [and degenerate (...,) bool].
    """
    src, dst = source.float(), target.float()
    w = torch.ones(src.shape[:-1], device=src.device) if weights is None else weights.float()
    usable = torch.isfinite(src).all(-1) & torch.isfinite(dst).all(-1) & torch.isfinite(w) & (w > 0)
    w = torch.where(usable, w, torch.zeros_like(w))
    src = torch.where(usable[..., None], src, torch.zeros_like(src))
    dst = torch.where(usable[..., None], dst, torch.zeros_like(dst))
    total = w.sum(dim=-1, keepdim=True)
    no_weight = total[..., 0] <= 0
    w = w / torch.where(total > 0, total, torch.ones_like(total))
    src_mean = (src * w[..., None]).sum(dim=-2)
    dst_mean = (dst * w[..., None]).sum(dim=-2)
    cross = torch.einsum(
        "...p,...pi,...pj->...ij", w, dst - dst_mean[..., None, :], src - src_mean[..., None, :]
    )
    flat = cross.abs().amax(dim=(-1, -2))
    spread = ((src - src_mean[..., None, :]).norm(dim=-1) * w).sum(-1)
    rank_deficient = (flat <= 1e-12 * spread.clamp(min=1e-30) ** 2) | (flat == 0)
    safe_cross = torch.where(rank_deficient[..., None, None], torch.eye(3, device=src.device), cross)
    rotation = _special_procrustes(safe_cross)
    degenerate = no_weight | rank_deficient | ~torch.isfinite(rotation).all(-1).all(-1)
    rotation = torch.where(degenerate[..., None, None], torch.eye(3, device=src.device), rotation)
    translation = dst_mean - torch.einsum("...ij,...j->...i", rotation, src_mean)
    translation = torch.where(
        torch.isfinite(translation).all(-1, keepdim=True) & ~no_weight[..., None],
        translation,
        torch.zeros_like(translation),
    )
    if return_degenerate:
        return rotation, translation, degenerate
    return rotation, translation


def pose_matrix(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """R (..., 3, 3), t (..., 3) -> (..., 4, 4) [[R, t], [0, 0, 0, 1]]."""
    out = torch.zeros(*rotation.shape[:-2], 4, 4, dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def camera_poses_from_pointmaps(
    local_points: torch.Tensor, points: torch.Tensor, conf: torch.Tensor | None = None
) -> torch.Tensor:
    """Camera-to-world poses aligning each local pointmap onto its global one (MUSt3R `c2w`).

    local_points, points: (..., H, W, 3); conf: (..., H, W) >= 1 (weights conf - 1) or None.
    Returns (..., 4, 4).
    """
    batch = local_points.shape[:-3]
    src = local_points.reshape(*batch, -1, 3)
    dst = points.reshape(*batch, -1, 3)
    weights = None if conf is None else conf.reshape(*batch, -1) - 1.0
    rotation, translation = rigid_registration(src, dst, weights)
    return pose_matrix(rotation, translation)


def intrinsics_from_focal(
    focal: torch.Tensor | float, height: int, width: int, principal_point: torch.Tensor | None = None
) -> torch.Tensor:
    """focal (...,) -> K (..., 3, 3) with fx = fy = focal and principal point (W/2, H/2) unless given."""
    focal = torch.as_tensor(focal, dtype=torch.float32)
    K = torch.zeros(*focal.shape, 3, 3, dtype=focal.dtype, device=focal.device)
    K[..., 0, 0] = focal
    K[..., 1, 1] = focal
    if principal_point is None:
        K[..., 0, 2] = width / 2.0
        K[..., 1, 2] = height / 2.0
    else:
        pp = principal_point.to(focal).expand(*focal.shape, 2)
        K[..., 0, 2] = pp[..., 0]
        K[..., 1, 2] = pp[..., 1]
    K[..., 2, 2] = 1.0
    return K


def unproject_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """depth (B, H, W) z-depth, K (B, 3, 3) -> (B, H, W, 3) points in the camera frame
    (`pano3d.geometry.transforms.depth_to_local_points`)."""
    return depth_to_local_points(depth, K)


def project_points(
    points: torch.Tensor, K: torch.Tensor, eps: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame points (B, ..., 3), K (B, 3, 3) -> pixels (B, ..., 2) (u, v), depth (B, ...).

    Points with depth <= eps get non-finite-free pixels computed with depth clamped to eps; use the
    returned depth to mask them.
    """
    B = points.shape[0]
    view = (B,) + (1,) * (points.dim() - 2)
    fx, fy = K[:, 0, 0].view(view), K[:, 1, 1].view(view)
    cx, cy = K[:, 0, 2].view(view), K[:, 1, 2].view(view)
    z = points[..., 2]
    z_safe = z.clamp(min=eps)
    u = fx * points[..., 0] / z_safe + cx
    v = fy * points[..., 1] / z_safe + cy
    return torch.stack((u, v), dim=-1), z
