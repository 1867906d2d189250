"""Scene-level panoptic quality (PQ / SQ / RQ), following panoptic-lifting's `util/panoptic_quality.py`
(nihalsid/panoptic-lifting @ b8ad4f59, itself derived from torchmetrics).

All pixels of all frames of one scene form one set, so instance ids must be consistent across frames.
1. Pixels whose GT class equals `gt_ignore_label` are dropped (panoptic-lifting drops GT class 0; our
   in-memory convention is -1).
2. Classes of `things | stuff` absent from both prediction and GT are dropped, and so are classes covering
   less than `robust` (0.5 %) of the remaining pixels in the prediction or in the GT. Pixels of dropped or
   unknown classes become *void*. Stuff pixels get instance id 0 (one segment per stuff class).
3. A predicted and a GT segment of the same class match when
   IoU = |p ∩ g| / (|p| - |p ∩ void_gt| + |g| - |g ∩ void_pred| - |p ∩ g|) > 0.5 (unique by construction).
4. Unmatched GT segments more than half covered by predicted void are not FN; unmatched predicted
   segments more than half on GT void are not FP.
5. Per class: PQ = sum IoU / (TP + FP/2 + FN/2), SQ = sum IoU / TP, RQ = TP / (TP + FP/2 + FN/2), each 0 when
   its denominator is 0; PQ / SQ / RQ = mean over the remaining classes (NaN if none remain).
Across scenes we report the plain mean of per-scene values (scenes sorted by name, so shards merge exactly).

Reference variants (both off by default; docs/evaluation.md):
* `float32_areas=True`: panoptic-lifting divides its int64 areas with torch's default dtype, float32, so every
  segment IoU, the void ratios and the 0.5 % fractions are float32 (PQ off by ~1e-8 from the exact value);
  this reproduces a stock run. Off: float64 (panoptic-lifting's value under float64 default dtype).
* `pred_void_as_stuff=True`: panoptic-lifting's `get_thing_semantics()` marks class 0 as stuff, so a predicted
  0 is a stuff class of its own (an extra segment, usually an FP, and an extra class with PQ 0). With this
  flag predicted `pred_void_label` pixels are such a class; off, they are void (our convention).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


@dataclass
class PanopticResult:
    """Scene PQ / SQ / RQ in [0, 1]; `per_class` maps class id -> dict(pq, sq, rq, tp, fp, fn)."""

    pq: float
    sq: float
    rq: float
    pq_things: float
    pq_stuff: float
    per_class: dict[int, dict[str, float]]


def _ratio(num, den, float32: bool) -> np.ndarray:
    """num / den in float64, or as torch's float32 true division of int64 tensors."""
    if float32:
        return np.asarray(num, np.float32) / np.asarray(den, np.float32)
    return np.asarray(num, np.float64) / np.asarray(den, np.float64)


def _robust_drop(labels: np.ndarray, robust: float, float32: bool = False) -> set[int]:
    if labels.size == 0:
        return set()
    values, counts = np.unique(labels, return_counts=True)
    limit = np.float32(robust) if float32 else robust
    return set(values[_ratio(counts, counts.sum(), float32) < limit].tolist())


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def scene_panoptic_quality(
    gt_semantic: np.ndarray,
    gt_instance: np.ndarray,
    pred_semantic: np.ndarray,
    pred_instance: np.ndarray,
    thing_classes: Iterable[int],
    stuff_classes: Iterable[int],
    gt_ignore_label: int = -1,
    robust: float = 0.005,
    float32_areas: bool = False,
    pred_void_as_stuff: bool = False,
    pred_void_label: int = -1,
) -> PanopticResult:
    """PQ of one scene. All four arrays have the same shape, e.g. (N, H, W); instance ids >= 0.
    Reference variants (`float32_areas`, `pred_void_as_stuff`): module docstring."""
    gt_sem = np.asarray(gt_semantic, np.int64).reshape(-1)
    gt_ins = np.asarray(gt_instance, np.int64).reshape(-1)
    pr_sem = np.asarray(pred_semantic, np.int64).reshape(-1)
    pr_ins = np.asarray(pred_instance, np.int64).reshape(-1)
    if not (gt_sem.shape == gt_ins.shape == pr_sem.shape == pr_ins.shape):
        raise ValueError("panoptic quality: GT and prediction arrays must have the same shape")
    keep = gt_sem != gt_ignore_label
    gt_sem, gt_ins, pr_sem, pr_ins = gt_sem[keep], gt_ins[keep], pr_sem[keep], pr_ins[keep]
    things, stuff = set(int(c) for c in thing_classes), set(int(c) for c in stuff_classes)
    if things & stuff:
        raise ValueError("thing and stuff classes must be disjoint")
    if pred_void_as_stuff:
        if pred_void_label in things | stuff:
            raise ValueError(f"pred_void_label {pred_void_label} is a class id")
        stuff.add(pred_void_label)
    present = set(np.unique(gt_sem).tolist()) | set(np.unique(pr_sem).tolist())
    dropped = _robust_drop(pr_sem, robust, float32_areas) | _robust_drop(gt_sem, robust, float32_areas)
    things = {c for c in things if c in present and c not in dropped}
    stuff = {c for c in stuff if c in present and c not in dropped}
    classes = sorted(things) + sorted(stuff)
    void_class = 1 + max([0, *things, *stuff])

    def preprocess(sem: np.ndarray, ins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sem = sem.copy()
        ins = np.maximum(ins, 0)
        ins = np.where(np.isin(sem, list(stuff)), 0, ins)
        known = np.isin(sem, classes)
        return np.where(known, sem, void_class), np.where(known, ins, 0)

    gt_sem, gt_ins = preprocess(gt_sem, gt_ins)
    pr_sem, pr_ins = preprocess(pr_sem, pr_ins)
    stride = int(max(gt_ins.max(initial=0), pr_ins.max(initial=0))) + 1
    void_key = void_class * stride
    gt_key, pr_key = gt_sem * stride + gt_ins, pr_sem * stride + pr_ins
    gt_segments, gt_inverse, gt_area = np.unique(gt_key, return_inverse=True, return_counts=True)
    pr_segments, pr_inverse, pr_area = np.unique(pr_key, return_inverse=True, return_counts=True)
    pairs, pair_area = np.unique(
        pr_inverse.reshape(-1).astype(np.int64) * len(gt_segments) + gt_inverse.reshape(-1),
        return_counts=True,
    )
    pair_pr, pair_gt = pairs // max(len(gt_segments), 1), pairs % max(len(gt_segments), 1)
    gt_void_idx = np.flatnonzero(gt_segments == void_key)
    pr_void_idx = np.flatnonzero(pr_segments == void_key)
    # area of each predicted segment on GT void, and of each GT segment under predicted void
    pr_on_void = np.zeros(len(pr_segments), np.int64)
    gt_under_void = np.zeros(len(gt_segments), np.int64)
    if len(gt_void_idx):
        sel = pair_gt == gt_void_idx[0]
        pr_on_void[pair_pr[sel]] = pair_area[sel]
    if len(pr_void_idx):
        sel = pair_pr == pr_void_idx[0]
        gt_under_void[pair_gt[sel]] = pair_area[sel]

    class_index = {c: i for i, c in enumerate(classes)}
    iou_sum = np.zeros(len(classes))
    tp = np.zeros(len(classes), np.int64)
    fp = np.zeros(len(classes), np.int64)
    fn = np.zeros(len(classes), np.int64)
    gt_class, pr_class = gt_segments // stride, pr_segments // stride
    candidate = (gt_segments[pair_gt] != void_key) & (pr_class[pair_pr] == gt_class[pair_gt])
    union = (
        pr_area[pair_pr] - pr_on_void[pair_pr] + gt_area[pair_gt] - gt_under_void[pair_gt] - pair_area
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, _ratio(pair_area, np.where(union > 0, union, 1), float32_areas), 0.0)
    iou = iou.astype(np.float64)  # a float32 IoU is added exactly to the float64 sums, as in the reference
    matched = candidate & (iou > 0.5)
    gt_matched = np.zeros(len(gt_segments), bool)
    pr_matched = np.zeros(len(pr_segments), bool)
    gt_matched[pair_gt[matched]] = True
    pr_matched[pair_pr[matched]] = True
    for pair in np.flatnonzero(matched):
        ci = class_index[int(gt_class[pair_gt[pair]])]
        iou_sum[ci] += iou[pair]
        tp[ci] += 1
    for g in np.flatnonzero(~gt_matched & (gt_segments != void_key)):
        if _ratio(gt_under_void[g], gt_area[g], float32_areas) <= 0.5:
            fn[class_index[int(gt_class[g])]] += 1
    for p in np.flatnonzero(~pr_matched & (pr_segments != void_key)):
        if _ratio(pr_on_void[p], pr_area[p], float32_areas) <= 0.5:
            fp[class_index[int(pr_class[p])]] += 1

    denom = tp + 0.5 * fp + 0.5 * fn
    pq = np.where(denom > 0, iou_sum / np.where(denom > 0, denom, 1), 0.0)
    sq = np.where(tp > 0, iou_sum / np.maximum(tp, 1), 0.0)
    rq = np.where(denom > 0, tp / np.where(denom > 0, denom, 1), 0.0)
    per_class = {
        c: {"pq": float(pq[i]), "sq": float(sq[i]), "rq": float(rq[i]),
            "tp": int(tp[i]), "fp": int(fp[i]), "fn": int(fn[i])}
        for i, c in enumerate(classes)
    }  # fmt: skip
    num_things = len(things)
    return PanopticResult(
        pq=_mean(pq.tolist()), sq=_mean(sq.tolist()), rq=_mean(rq.tolist()),
        pq_things=_mean(pq[:num_things].tolist()), pq_stuff=_mean(pq[num_things:].tolist()),
        per_class=per_class,
    )  # fmt: skip
