"""Matched-instance mIoU / mAcc, equal to IGGT's `evaluate_matched_instances` (lifuguan/IGGT_official
@ bec6604e, `iggt/metrics.py`).

For a GT id map and a predicted id map of the same shape (one frame (H, W), or a whole scene (N, H, W)):
1. one boolean mask per non-zero id present, in ascending id order (no void handling: every pixel counts);
2. IoU matrix (G, P) = |g ∩ p| / |g ∪ p|; Hungarian assignment minimising 1 - IoU
   (`scipy.optimize.linear_sum_assignment`);
3. assigned pairs with IoU >= 0.5 are matches; mIoU = mean matched IoU, mAcc = mean |g ∩ p| / |g|;
4. no GT, no prediction or no match -> (0, 0, 0 matches), as IGGT returns.
IGGT's repository does not call this function, so how it is aggregated is ours: `per_frame` scores each
frame on its own (per-frame ids), `scene` pools all frames (ids must be consistent across frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

IOU_THRESHOLD = 0.5


@dataclass
class MatchedInstances:
    miou: float
    macc: float
    num_matches: int


def _overlaps(gt_ids: np.ndarray, pred_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection counts (G, P) and areas (G,), (P,) of the non-zero ids, ascending."""
    gt_ids = np.asarray(gt_ids, np.int64).reshape(-1)
    pred_ids = np.asarray(pred_ids, np.int64).reshape(-1)
    gt_values, gt_index = np.unique(gt_ids, return_inverse=True)
    pred_values, pred_index = np.unique(pred_ids, return_inverse=True)
    joint = np.bincount(
        gt_index.reshape(-1) * len(pred_values) + pred_index.reshape(-1),
        minlength=len(gt_values) * len(pred_values),
    ).reshape(len(gt_values), len(pred_values))
    keep_gt, keep_pred = gt_values != 0, pred_values != 0
    inter = joint[keep_gt][:, keep_pred]
    return inter, joint.sum(axis=1)[keep_gt], joint.sum(axis=0)[keep_pred]


def matched_instances(
    gt_ids: np.ndarray, pred_ids: np.ndarray, iou_threshold: float = IOU_THRESHOLD
) -> MatchedInstances:
    """Hungarian-matched mIoU / mAcc of two id maps of the same shape (0 = no instance)."""
    if np.shape(gt_ids) != np.shape(pred_ids):
        raise ValueError(f"matched instances: GT shape {np.shape(gt_ids)} != prediction {np.shape(pred_ids)}")
    inter, gt_area, pred_area = _overlaps(gt_ids, pred_ids)
    if inter.size == 0:
        return MatchedInstances(0.0, 0.0, 0)
    union = gt_area[:, None] + pred_area[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    rows, cols = linear_sum_assignment(1.0 - iou)
    good = iou[rows, cols] >= iou_threshold
    if not good.any():
        return MatchedInstances(0.0, 0.0, 0)
    rows, cols = rows[good], cols[good]
    acc = inter[rows, cols] / gt_area[rows]
    return MatchedInstances(float(np.mean(iou[rows, cols])), float(np.mean(acc)), int(good.sum()))


def per_frame_matched_instances(gt_ids: np.ndarray, pred_ids: np.ndarray) -> list[MatchedInstances]:
    """`matched_instances` of each frame of (N, H, W) id maps."""
    gt_ids, pred_ids = np.asarray(gt_ids), np.asarray(pred_ids)
    if gt_ids.shape != pred_ids.shape:
        raise ValueError(f"matched instances: GT shape {gt_ids.shape} != prediction {pred_ids.shape}")
    return [matched_instances(g, p) for g, p in zip(gt_ids, pred_ids)]
