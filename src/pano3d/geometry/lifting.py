"""Camera poses robust to stray pixels, and global points that agree with their own depth.

The online backbone predicts two pointmaps per frame: `points` in the reference camera's frame and
`local_points` in the frame's own camera. A camera pose is the rigid fit of one onto the other
(MUSt3R's `c2w`). A pixel whose global point disagrees with its own local point seen from that pose
is an inconsistent prediction. The v1 `pano3d-synth-small` had one such pixel per 16x16 patch
(row 2, column 10: rows `c * 256 + 42` of its linear head for the three global channels learnt a
large output; the local channels and the confidence are ordinary there), which put points
kilometres away. Any model can produce a few, so inference:

1. fits the pose, drops the pixels whose residual is far above the frame's (`rtol` x their distance
   to the camera at least) and fits again on the rest, a few times (`robust_camera_poses`);
2. replaces each remaining inconsistent global point by its local point seen from the pose, i.e. the
   point at the pixel's own predicted depth along its ray (`reconcile_points`).

Training is untouched: the losses read the backbone's raw pointmaps.
"""

from __future__ import annotations

import torch

from pano3d.geometry.cameras import camera_poses_from_pointmaps

DEFAULT_RTOL = 0.5  # residual / distance to the camera above which a global point is inconsistent


def local_to_world(local_points: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """local_points (N, H, W, 3), c2w poses (N, 4, 4) -> (N, H, W, 3)."""
    rotation, translation = poses[:, None, None, :3, :3].float(), poses[:, None, None, :3, 3].float()
    return (rotation @ local_points.float()[..., None])[..., 0] + translation


def relative_residual(local_points: torch.Tensor, points: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """|points - pose @ local| / |local| per pixel: (N, H, W) (inf where the local point is 0)."""
    distance = local_points.float().norm(dim=-1)
    error = (points.float() - local_to_world(local_points, poses)).norm(dim=-1)
    return error / distance.clamp(min=1e-12)


def robust_camera_poses(
    local_points: torch.Tensor,
    points: torch.Tensor,
    conf: torch.Tensor | None,
    rtol: float = DEFAULT_RTOL,
    iterations: int = 3,
) -> torch.Tensor:
    """c2w poses (N, 4, 4) from (N, H, W, 3) pointmaps, refitted without the inconsistent pixels.

    conf (N, H, W) >= 1 weights the fit by conf - 1 (as MUSt3R) or uniformly when None. Each
    refit keeps the pixels whose residual is at most max(rtol, 3 x the frame's median residual),
    so a first fit spoilt by far outliers still keeps the bulk of the frame.
    """
    weights = torch.ones_like(local_points[..., 0]) if conf is None else conf.float() - 1.0
    poses = camera_poses_from_pointmaps(local_points, points, weights + 1.0)
    for _ in range(iterations):
        residual = relative_residual(local_points, points, poses).nan_to_num(float("inf"))
        median = residual.flatten(1).median(dim=1).values
        threshold = torch.maximum(torch.full_like(median, rtol), 3.0 * median)
        inliers = residual <= threshold[:, None, None]
        poses = camera_poses_from_pointmaps(local_points, points, torch.where(inliers, weights, 0.0) + 1.0)
    return poses


def reconcile_points(
    local_points: torch.Tensor, points: torch.Tensor, poses: torch.Tensor, rtol: float = DEFAULT_RTOL
) -> tuple[torch.Tensor, int]:
    """Global points (N, H, W, 3) with every inconsistent one replaced by pose @ its local point.

    Returns (points, number replaced); non-finite values are left for the caller to drop.
    """
    residual = relative_residual(local_points, points, poses)
    replace = ~(residual <= rtol) & torch.isfinite(local_points).all(dim=-1)
    if not bool(replace.any()):
        return points, 0
    fixed = torch.where(replace[..., None], local_to_world(local_points, poses), points.float())
    return fixed, int(replace.sum())
