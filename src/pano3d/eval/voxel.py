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


def unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`np.unique(keys, axis=0, return_inverse=True)` for integer keys (M, 3), through a 1-D linear index
    when the key range allows it (much faster). Returns unique rows (U, 3), ascending, and inverse (M,)."""
    keys = np.asarray(keys, np.int64).reshape(-1, 3)
    if len(keys) == 0:
        return keys, np.zeros(0, np.int64)
    low = keys.min(axis=0)
    span = keys.max(axis=0) - low + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        rows, inverse = np.unique(keys, axis=0, return_inverse=True)
        return rows, inverse.reshape(-1)
    shifted = keys - low
    linear = (shifted[:, 0] * span[1] + shifted[:, 1]) * span[2] + shifted[:, 2]
    unique_linear, inverse = np.unique(linear, return_inverse=True)
    rows = np.stack(
        [unique_linear // (span[1] * span[2]), (unique_linear // span[2]) % span[1], unique_linear % span[2]],
        axis=1,
    )
    return rows + low, inverse.reshape(-1)


def voxelize_labels(
    points: np.ndarray, labels: np.ndarray, voxel_size: float, min_points: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Majority class per occupied voxel (ties -> smallest class index).

    points (M, 3), labels (M,) class indices >= 0. Returns voxel keys floor(p / voxel_size) (U, 3) int64
    in ascending row order and their classes (U,); voxels with fewer than `min_points` points are left out.
    """
    if len(points) == 0:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    labels = np.asarray(labels, np.int64)
    keys = np.floor(np.asarray(points, np.float64) / voxel_size).astype(np.int64)
    unique_keys, inverse = unique_rows(keys)
    stride = int(labels.max()) + 1
    pairs, counts = np.unique(inverse * stride + labels, return_counts=True)
    voxel, cls = pairs // stride, pairs % stride
    order = np.lexsort((cls, -counts, voxel))  # per voxel: most votes first, then smallest class
    first = order[np.r_[True, voxel[order][1:] != voxel[order][:-1]]]
    dense = np.bincount(inverse, minlength=len(unique_keys)) >= min_points
    return unique_keys[dense], cls[first][dense]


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
    gt_keys, gt_class = voxelize_labels(gt_points[gt_keep], gt_index[gt_keep], voxel_size)
    pred_keys, pred_class = voxelize_labels(
        pred_points[pred_keep], pred_index[pred_keep], voxel_size, min_points_per_voxel
    )
    all_keys, inverse = unique_rows(np.concatenate([gt_keys, pred_keys]))
    gt_at = np.full(len(all_keys), -1, np.int64)
    pred_at = np.full(len(all_keys), -1, np.int64)
    gt_at[inverse[: len(gt_keys)]] = gt_class
    pred_at[inverse[len(gt_keys) :]] = pred_class
    agree = gt_at == pred_at
    tp = np.bincount(gt_at[(gt_at >= 0) & agree], minlength=num_classes)
    fn = np.bincount(gt_at[(gt_at >= 0) & ~agree], minlength=num_classes)
    fp = np.bincount(pred_at[(pred_at >= 0) & ~agree], minlength=num_classes)
    return VoxelCounts(tp, fp, fn)
