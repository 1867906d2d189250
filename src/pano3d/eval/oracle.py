"""Oracle substitutions: a prediction's cameras, depths or both replaced by ground truth.

`apply_oracle(gt, pred, kind)` returns the prediction with
* "cameras": the GT poses and intrinsics (at the prediction's resolution) instead of the predicted
  ones, the predicted depth kept;
* "depth": the GT depth (at the prediction's resolution; the predicted depth where GT has none)
  instead of the predicted one, the predicted cameras kept;
* "geometry": both,
and its points lifted again from that depth, intrinsics and poses: everything downstream of the
lifting (the aligned point cloud, voxel labels, camera metrics) sees the substitution, while the
network's outputs (segmentation, confidence) stay predicted. The part that stays predicted is
first brought to the GT's metric scale by one factor per scene, measured on that part itself, so
that predicted and GT parts combine and a correct part stays exactly correct: the predicted depth
by the median of GT / predicted depth over the pixels both have ("cameras"), the predicted camera
translations by the scale of the Sim(3) taking the predicted camera centres onto the GT ones
("depth"; the depth median where that alignment is degenerate, e.g. fewer than 3 frames).
Frames without a finite GT pose keep their predicted pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pano3d.eval.scene import SceneGroundTruth, ScenePrediction, depth_at_resolution
from pano3d.geometry.alignment import umeyama_alignment
from pano3d.geometry.arrays import lift_depth

ORACLES = ("cameras", "depth", "geometry")


def metric_scale(gt_depth: np.ndarray, pred_depth: np.ndarray) -> float:
    """Median of gt / pred depth over pixels with both > 0 and finite (1.0 without any)."""
    both = np.isfinite(gt_depth) & np.isfinite(pred_depth) & (gt_depth > 0) & (pred_depth > 0)
    return float(np.median(gt_depth[both] / pred_depth[both])) if both.any() else 1.0


def _camera_scale(gt_c2w: np.ndarray, pred_c2w: np.ndarray, fallback: float) -> float:
    """Scale of the Sim(3) taking the predicted camera centres onto the GT ones (else `fallback`)."""
    sim3 = umeyama_alignment(pred_c2w[:, :3, 3], gt_c2w[:, :3, 3])
    return fallback if sim3.degenerate or not np.isfinite(sim3.scale) else float(sim3.scale)


def apply_oracle(gt: SceneGroundTruth, pred: ScenePrediction, kind: str) -> ScenePrediction:
    """The prediction with `kind` (one of `ORACLES`) replaced by GT (module doc); same frames."""
    if kind not in ORACLES:
        raise ValueError(f"unknown oracle {kind!r}; use one of {', '.join(ORACLES)}")
    missing = [k for k in ("points", "depth", "camera_poses", "intrinsics") if getattr(pred, k) is None]
    if missing:
        raise ValueError(f"the {kind} oracle needs predicted {', '.join(missing)}")
    gt_depth, gt_k = depth_at_resolution(gt, pred.size)
    depth_scale = metric_scale(gt_depth, np.asarray(pred.depth, np.float64))
    depth = np.asarray(pred.depth, np.float64) * depth_scale
    poses = np.array(pred.camera_poses, np.float64, copy=True)
    intrinsics = np.asarray(pred.intrinsics, np.float64)
    has_pose = np.isfinite(gt.poses).all(axis=(1, 2))
    if kind in ("cameras", "geometry"):
        poses[has_pose] = np.asarray(gt.poses, np.float64)[has_pose]
        intrinsics = gt_k
    else:
        poses[:, :3, 3] *= _camera_scale(gt.poses[has_pose], poses[has_pose], depth_scale)
    if kind in ("depth", "geometry"):
        depth = np.where(gt_depth > 0, gt_depth, depth)
    points = lift_depth(depth, intrinsics, poses)
    return replace(pred, points=points, depth=depth, camera_poses=poses, intrinsics=intrinsics)
