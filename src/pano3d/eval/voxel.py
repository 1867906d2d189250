"""Voxel-based 3D semantic mIoU (IGGT protocol as described in the Pano3D paper; no official code exists).

Both labelled point clouds (already in the same frame, e.g. the prediction after Sim(3) alignment) are
voxelised on the grid floor(p / voxel_size) (0.1 m by default, shared origin). Each occupied voxel gets
the majority class of its points (ties -> smallest class index; our choice). Only points whose label is
one of the evaluated class ids take part; the others (ignore, e.g. -1) are dropped before voxelising.
For class c, a voxel is
* TP if occupied in both clouds and labelled c in both;
* FN if labelled c in GT and empty or labelled otherwise in the prediction;
* FP if labelled c in the prediction and empty or labelled otherwise in GT.
IoU_c = TP / (TP + FP + FN); mIoU = nanmean over classes. The counts add up over scenes (pooled mIoU).
Optional filters on the prediction: drop points with confidence below `min_confidence`, and voxels
holding fewer than `min_points_per_voxel` predicted points (density filter).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pano3d.eval.semantic import labels_to_index


@dataclass
class VoxelCounts:
    """Per-class voxel TP / FP / FN, shape (C,) each; additive over scenes."""

    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray

    def __add__(self, other: VoxelCounts) -> VoxelCounts:
        return VoxelCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    def iou(self) -> np.ndarray:
        denom = (self.tp + self.fp + self.fn).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(denom > 0, self.tp / np.where(denom > 0, denom, 1), np.nan)

    def miou(self) -> float:
        iou = self.iou()
        return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")


def voxelize_labels(
    points: np.ndarray, labels: np.ndarray, num_classes: int, voxel_size: float, min_points: int = 1
) -> dict[tuple[int, int, int], int]:
    """Majority class per occupied voxel. points (M, 3), labels (M,) class indices in [0, C)."""
    if len(points) == 0:
        return {}
    keys = np.floor(points / voxel_size).astype(np.int64)
    unique_keys, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    votes = np.zeros((len(unique_keys), num_classes), np.int64)
    np.add.at(votes, (inverse, labels), 1)
    winners = votes.argmax(axis=1)
    dense = votes.sum(axis=1) >= min_points
    return {tuple(k): int(c) for k, c in zip(unique_keys[dense].tolist(), winners[dense])}


def voxel_counts(
    gt_points: np.ndarray,
    gt_labels: np.ndarray,
    pred_points: np.ndarray,
    pred_labels: np.ndarray,
    class_ids: Sequence[int],
    voxel_size: float = 0.1,
    pred_confidence: np.ndarray | None = None,
    min_confidence: float | None = None,
    min_points_per_voxel: int = 1,
) -> VoxelCounts:
    """Voxel TP / FP / FN per class for one scene (module rules).

    gt_points (M, 3), gt_labels (M,), pred_points (K, 3), pred_labels (K,), pred_confidence (K,) optional.
    Non-finite points are dropped.
    """
    gt_points = np.asarray(gt_points, np.float64).reshape(-1, 3)
    pred_points = np.asarray(pred_points, np.float64).reshape(-1, 3)
    gt_index = labels_to_index(np.asarray(gt_labels).reshape(-1), class_ids)
    pred_index = labels_to_index(np.asarray(pred_labels).reshape(-1), class_ids)
    gt_keep = (gt_index >= 0) & np.isfinite(gt_points).all(axis=1)
    pred_keep = (pred_index >= 0) & np.isfinite(pred_points).all(axis=1)
    if pred_confidence is not None and min_confidence is not None:
        pred_keep &= np.asarray(pred_confidence, np.float64).reshape(-1) >= min_confidence
    num_classes = len(class_ids)
    gt_vox = voxelize_labels(gt_points[gt_keep], gt_index[gt_keep], num_classes, voxel_size)
    pred_vox = voxelize_labels(
        pred_points[pred_keep], pred_index[pred_keep], num_classes, voxel_size, min_points_per_voxel
    )
    tp = np.zeros(num_classes, np.int64)
    fp = np.zeros(num_classes, np.int64)
    fn = np.zeros(num_classes, np.int64)
    for key, gt_class in gt_vox.items():
        pred_class = pred_vox.get(key)
        if pred_class == gt_class:
            tp[gt_class] += 1
        else:
            fn[gt_class] += 1
            if pred_class is not None:
                fp[pred_class] += 1
    for key, pred_class in pred_vox.items():
        if key not in gt_vox:
            fp[pred_class] += 1
    return VoxelCounts(tp, fp, fn)
