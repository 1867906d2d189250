"""Semantic segmentation metrics from a confusion matrix (rules of ScanNet's `evaluate_semantic_label.py`).

For class ids c_1..c_C and one extra "unknown" column:
* a sample whose GT id is not one of the class ids is skipped entirely (ignore / void, e.g. -1 or 0);
* a prediction that is not one of the class ids goes to the unknown column;
* TP_c = K[c, c], FN_c = row sum (all C+1 columns) - TP_c, FP_c = column sum over GT rows - TP_c;
* IoU_c = TP_c / (TP_c + FP_c + FN_c) (NaN when the denominator is 0; the official code crashes there),
  Acc_c = TP_c / (TP_c + FN_c) (NaN without GT);
* mIoU = nanmean of IoU_c, mAcc = mean of Acc_c over the classes with GT.
The same function serves 3D vertices (ScanNet benchmark) and 2D pixels (IGGT 2D mIoU / mAcc).
Confusion matrices of several scenes add up, so sharded runs merge exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SCANNET20_CLASS_IDS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
SCANNET20_CLASS_NAMES = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf", "picture",
    "counter", "desk", "curtain", "refrigerator", "shower curtain", "toilet", "sink", "bathtub",
    "otherfurniture",
)  # fmt: skip


def labels_to_index(labels: np.ndarray, class_ids: Sequence[int]) -> np.ndarray:
    """Position of each label in `class_ids` (same shape as `labels`), -1 for labels not in it."""
    labels = np.asarray(labels, np.int64)
    ids = np.asarray(class_ids, np.int64)
    if len(ids) == 0:
        return np.full(labels.shape, -1, np.int64)
    sorter = np.argsort(ids)
    sorted_ids = ids[sorter]
    pos = np.clip(np.searchsorted(sorted_ids, labels), 0, len(ids) - 1)
    return np.where(sorted_ids[pos] == labels, sorter[pos], -1)


def confusion_matrix(gt: np.ndarray, pred: np.ndarray, class_ids: Sequence[int]) -> np.ndarray:
    """Confusion counts (C, C + 1): rows = GT class index, cols = predicted class index, col C = unknown.

    gt, pred: integer label arrays of the same shape (any shape, e.g. (V,) or (N, H, W)).
    """
    gt = np.asarray(gt).reshape(-1).astype(np.int64)
    pred = np.asarray(pred).reshape(-1).astype(np.int64)
    if gt.shape != pred.shape:
        raise ValueError(f"gt has {gt.size} labels, pred has {pred.size}")
    num_classes = len(class_ids)
    gt_index = labels_to_index(gt, class_ids)
    pred_index = labels_to_index(pred, class_ids)
    valid = gt_index >= 0
    pred_index = np.where(pred_index >= 0, pred_index, num_classes)
    flat = gt_index[valid] * (num_classes + 1) + pred_index[valid]
    return np.bincount(flat, minlength=num_classes * (num_classes + 1)).reshape(num_classes, num_classes + 1)


@dataclass
class SemanticResult:
    """IoU / accuracy in [0, 1] (NaN where undefined); tp, fp, fn per class, shape (C,)."""

    miou: float
    macc: float
    iou: np.ndarray
    acc: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    class_names: tuple[str, ...]

    def per_class(self) -> dict[str, dict[str, float]]:
        return {
            name: {"iou": float(self.iou[i]), "acc": float(self.acc[i]), "tp": int(self.tp[i]),
                   "fp": int(self.fp[i]), "fn": int(self.fn[i])}
            for i, name in enumerate(self.class_names)
        }  # fmt: skip


def semantic_metrics(confusion: np.ndarray, class_names: Sequence[str]) -> SemanticResult:
    """Per-class IoU / accuracy and their means from a (C, C + 1) confusion matrix (module rules)."""
    confusion = np.asarray(confusion, np.int64)
    num_classes = confusion.shape[0]
    if confusion.shape != (num_classes, num_classes + 1) or len(class_names) != num_classes:
        raise ValueError(f"confusion must be (C, C+1) with C = {len(class_names)}, got {confusion.shape}")
    tp = np.diagonal(confusion[:, :num_classes]).copy()
    fn = confusion.sum(axis=1) - tp
    fp = confusion[:, :num_classes].sum(axis=0) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = (tp + fp + fn).astype(np.float64)
        iou = np.where(denom > 0, tp / np.where(denom > 0, denom, 1), np.nan)
        gt_count = (tp + fn).astype(np.float64)
        acc = np.where(gt_count > 0, tp / np.where(gt_count > 0, gt_count, 1), np.nan)
    miou = float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")
    macc = float(np.nanmean(acc)) if np.isfinite(acc).any() else float("nan")
    return SemanticResult(miou, macc, iou, acc, tp, fp, fn, tuple(class_names))


def evaluate_labels(
    gt: np.ndarray, pred: np.ndarray, class_ids: Sequence[int], class_names: Sequence[str]
) -> SemanticResult:
    """One-call form: confusion of (gt, pred) then `semantic_metrics`."""
    return semantic_metrics(confusion_matrix(gt, pred, class_ids), class_names)


def folder_miou_panoptic_lifting(
    gt: np.ndarray, pred: np.ndarray, class_ids: Sequence[int], robust: float = 0.005
) -> tuple[float, np.ndarray]:
    """2D mIoU as panoptic-lifting's `calculate_iou_folders` (nihalsid/panoptic-lifting @ b8ad4f59) computes
    it: pixels whose GT is not a class are dropped (its GT class 0), and so are pixels whose prediction is
    not a class (written as a label outside its class range: `ConfusionMatrix` masks them) instead of
    counting as FN; IoU_c = TP / (TP + FP + FN) (NaN if 0 / 0); a class covering < `robust` of the pooled
    pixels in both GT and prediction is NaN; mIoU = nanmean. Returns (mIoU, per-class IoU (C,)).
    gt, pred: label arrays of the same shape, e.g. (N, H, W)."""
    return folder_miou_from_confusion(confusion_matrix(gt, pred, class_ids), robust)


def folder_miou_from_confusion(confusion: np.ndarray, robust: float = 0.005) -> tuple[float, np.ndarray]:
    """`folder_miou_panoptic_lifting` from a (C, C + 1) confusion (`confusion_matrix`): the unknown column,
    the pixels whose prediction is not a class, is dropped."""
    confusion = np.asarray(confusion, np.int64)[:, :-1]
    tp = np.diagonal(confusion).astype(np.float64)
    gt_count, pred_count = confusion.sum(axis=1), confusion.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = tp / (gt_count + pred_count - tp)
        total = confusion.sum()
        rare = (gt_count / total < robust) & (pred_count / total < robust)
    iou[rare] = np.nan
    miou = float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")
    return miou, iou
