"""ScanNet-style 3D instance average precision, following the official
`BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py` (ScanNet @ 3830fce7) step by step.

Definition (per class c and overlap threshold t, pooled over all scenes):

* GT instances are the unique non-zero vertex ids `g` with `g // label_divisor` in the class set; an
  instance takes part in matching only if it has at least `min_region_size` vertices. Every vertex whose
  id is not such an instance is *void*.
* Predictions whose label is not in the class set, or whose mask has fewer than `min_region_size`
  vertices, are dropped.
* Greedy matching: GT instances of c (ascending id) visit their overlapping predictions in prediction
  order; the first not-yet-visited prediction with IoU > t (strict) is the match (a TP with its score)
  and is marked visited; every further prediction above t for the same GT is a duplicate, pushed as a
  FP with score min(best, s) (the GT keeps max(best, s)) and *not* marked visited. An unmatched GT is
  a hard false negative.
* Every kept prediction of c that has IoU <= t with all same-class GTs (of any size) is a FP unless
  (void vertices + vertices of same-class GT smaller than `min_region_size`) / |mask| > t.
* AP: the official non-interpolated precision/recall integration with one PR point per unique score
  (see `average_precision`). AP is 0 when c has GT but no prediction, NaN when c has no GT.

Quirks kept from the official code (documented in docs/evaluation.md):
* A prediction with IoU > t against a GT *smaller* than `min_region_size` is neither TP nor FP.
* Duplicates are not marked visited, so a later GT can still match them (only possible for t < 0.5).
* The official code raises IndexError when a class has GT and predictions but no scored example at
  some threshold; we return AP = 0 there (recall is 0).
* The official visit order of candidate predictions is Python-2 dict order (arbitrary); we use
  prediction order, which is exact for t >= 0.5 and for any input where no prediction has IoU > t
  with two eligible GTs.

The per-scene outcome is kept as `InstanceMatchStats` (TP / FP examples with scores and hard-FN
counts per class and threshold). Stats of several scenes concatenate exactly, so sharded evaluation
followed by `merge` gives bit-identical AP to a single run.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pano3d.errors import UserError
from pano3d.eval.semantic import labels_to_index

SCANNET_INSTANCE_CLASS_IDS = (3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
SCANNET_INSTANCE_CLASS_NAMES = (
    "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf", "picture", "counter",
    "desk", "curtain", "refrigerator", "shower curtain", "toilet", "sink", "bathtub", "otherfurniture",
)  # fmt: skip


def official_overlaps() -> tuple[float, ...]:
    """The official thresholds: float64 `arange(0.5, 0.95, 0.05)` (0.5 ... 0.9, nine values) then 0.25."""
    return tuple(float(x) for x in np.append(np.arange(0.5, 0.95, 0.05), 0.25))


@dataclass(frozen=True)
class InstanceEvalSpec:
    """What is evaluated: class ids (`gt_id // label_divisor`), their names, thresholds, minimum size."""

    class_ids: tuple[int, ...] = SCANNET_INSTANCE_CLASS_IDS
    class_names: tuple[str, ...] = SCANNET_INSTANCE_CLASS_NAMES
    overlaps: tuple[float, ...] = field(default_factory=official_overlaps)
    min_region_size: int = 100
    label_divisor: int = 1000

    def __post_init__(self) -> None:
        if len(self.class_ids) != len(self.class_names):
            raise UserError(
                f"instance evaluation: {len(self.class_ids)} class ids but {len(self.class_names)} names"
            )
        if len(set(self.class_ids)) != len(self.class_ids):
            raise UserError("instance evaluation: duplicate class ids")


@dataclass
class InstanceMatchStats:
    """Sufficient statistics of the matching, for any number of scenes.

    Every pushed example e has a class index `example_class[e]` (into spec.class_ids), an overlap
    index `example_overlap[e]`, a flag `example_true[e]` (TP or FP) and a score `example_score[e]`;
    shapes (E,). `hard_false_negatives` (C, T) counts unmatched GTs; `has_gt` / `has_pred` (C,) say
    whether any scene had an eligible GT / a kept prediction of the class.
    """

    example_class: np.ndarray
    example_overlap: np.ndarray
    example_true: np.ndarray
    example_score: np.ndarray
    hard_false_negatives: np.ndarray
    has_gt: np.ndarray
    has_pred: np.ndarray

    @classmethod
    def empty(cls, num_classes: int, num_overlaps: int) -> InstanceMatchStats:
        return cls(
            example_class=np.zeros(0, np.int64),
            example_overlap=np.zeros(0, np.int64),
            example_true=np.zeros(0, bool),
            example_score=np.zeros(0, np.float64),
            hard_false_negatives=np.zeros((num_classes, num_overlaps), np.int64),
            has_gt=np.zeros(num_classes, bool),
            has_pred=np.zeros(num_classes, bool),
        )

    @classmethod
    def merge(cls, parts: Iterable[InstanceMatchStats]) -> InstanceMatchStats:
        parts = list(parts)
        if not parts:
            raise ValueError("merge needs at least one InstanceMatchStats")
        shapes = {p.hard_false_negatives.shape for p in parts}
        if len(shapes) != 1:
            raise UserError(f"cannot merge instance statistics of different shapes {sorted(shapes)}")
        return cls(
            example_class=np.concatenate([p.example_class for p in parts]),
            example_overlap=np.concatenate([p.example_overlap for p in parts]),
            example_true=np.concatenate([p.example_true for p in parts]),
            example_score=np.concatenate([p.example_score for p in parts]),
            hard_false_negatives=sum(p.hard_false_negatives for p in parts),
            has_gt=np.logical_or.reduce([p.has_gt for p in parts]),
            has_pred=np.logical_or.reduce([p.has_pred for p in parts]),
        )

    def to_json(self) -> dict:
        return {
            "example_class": self.example_class.tolist(),
            "example_overlap": self.example_overlap.tolist(),
            "example_true": self.example_true.astype(int).tolist(),
            "example_score": [float(s) for s in self.example_score],
            "hard_false_negatives": self.hard_false_negatives.tolist(),
            "has_gt": self.has_gt.astype(int).tolist(),
            "has_pred": self.has_pred.astype(int).tolist(),
        }

    @classmethod
    def from_json(cls, data: dict) -> InstanceMatchStats:
        try:
            return cls(
                example_class=np.asarray(data["example_class"], np.int64).reshape(-1),
                example_overlap=np.asarray(data["example_overlap"], np.int64).reshape(-1),
                example_true=np.asarray(data["example_true"], bool).reshape(-1),
                example_score=np.asarray(data["example_score"], np.float64).reshape(-1),
                hard_false_negatives=np.asarray(data["hard_false_negatives"], np.int64),
                has_gt=np.asarray(data["has_gt"], bool).reshape(-1),
                has_pred=np.asarray(data["has_pred"], bool).reshape(-1),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"malformed instance statistics in shard file: {exc}") from None


def _pair_intersections(
    gt_index: np.ndarray, pred_masks: np.ndarray, num_gt: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-zero |mask_p ∧ gt_g| for every (prediction, GT) pair, sorted by prediction then GT.

    gt_index (V,) int: GT instance index per vertex, -1 = none. pred_masks (P, V) bool.
    Returns pair_pred (M,), pair_gt (M,), pair_inter (M,).
    """
    pred_idx, vert_idx = np.nonzero(pred_masks)
    gt_of_vert = gt_index[vert_idx]
    keep = gt_of_vert >= 0
    keys = pred_idx[keep].astype(np.int64) * max(num_gt, 1) + gt_of_vert[keep]
    unique_keys, counts = np.unique(keys, return_counts=True)
    return unique_keys // max(num_gt, 1), unique_keys % max(num_gt, 1), counts.astype(np.int64)


def match_scene(
    gt_ids: np.ndarray,
    pred_masks: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    spec: InstanceEvalSpec | None = None,
) -> InstanceMatchStats:
    """Match the predictions of one scene against its GT (official rules; see module docstring).

    gt_ids (V,) int: `label * label_divisor + instance` per vertex, 0 = unannotated.
    pred_masks (P, V) bool (non-zero = inside), pred_labels (P,) int class ids, pred_scores (P,) float.
    Predictions are visited in the given order (the official prediction-file order).
    """
    spec = spec or InstanceEvalSpec()
    gt_ids = np.asarray(gt_ids, np.int64).reshape(-1)
    pred_labels = np.asarray(pred_labels, np.int64).reshape(-1)
    pred_scores = np.asarray(pred_scores, np.float64).reshape(-1)
    num_vertices = gt_ids.shape[0]
    pred_masks = (
        np.asarray(pred_masks).reshape(len(pred_labels), num_vertices if len(pred_labels) == 0 else -1) != 0
    )
    if pred_masks.shape[1] != num_vertices:
        raise UserError(f"prediction masks have {pred_masks.shape[1]} vertices, GT has {num_vertices}")
    if len(pred_scores) != len(pred_labels):
        raise UserError(f"{len(pred_labels)} prediction labels but {len(pred_scores)} scores")
    class_ids = np.asarray(spec.class_ids, np.int64)
    overlaps = np.asarray(spec.overlaps, np.float64)
    num_classes, num_overlaps = len(class_ids), len(overlaps)

    # GT instances: unique non-zero ids of an evaluated class (ascending), of any size.
    unique_ids, vertex_to_unique, unique_counts = np.unique(gt_ids, return_inverse=True, return_counts=True)
    unique_class = labels_to_index(unique_ids // spec.label_divisor, class_ids)
    is_instance = (unique_ids != 0) & (unique_class >= 0)
    gt_class = unique_class[is_instance]
    gt_size = unique_counts[is_instance].astype(np.int64)
    gt_eligible = gt_size >= spec.min_region_size
    unique_to_gt = np.full(len(unique_ids), -1, np.int64)
    unique_to_gt[is_instance] = np.arange(int(is_instance.sum()))
    gt_index = unique_to_gt[vertex_to_unique.reshape(-1)]
    is_void = gt_index < 0
    num_gt = len(gt_class)

    # Kept predictions, in prediction order.
    pred_class_all = labels_to_index(pred_labels, class_ids)
    pred_size_all = pred_masks.sum(axis=1).astype(np.int64) if len(pred_labels) else np.zeros(0, np.int64)
    kept = (pred_class_all >= 0) & (pred_size_all >= spec.min_region_size)
    masks = pred_masks[kept]
    pred_class = pred_class_all[kept]
    pred_size = pred_size_all[kept]
    pred_score = pred_scores[kept]
    pred_void = (masks & is_void[None, :]).sum(axis=1).astype(np.int64)

    pair_pred, pair_gt, pair_inter = _pair_intersections(gt_index, masks, num_gt)
    same_class = pred_class[pair_pred] == gt_class[pair_gt]
    pair_pred, pair_gt, pair_inter = pair_pred[same_class], pair_gt[same_class], pair_inter[same_class]
    pair_iou = pair_inter / (gt_size[pair_gt] + pred_size[pair_pred] - pair_inter)
    small_inter = np.bincount(
        pair_pred[~gt_eligible[pair_gt]], weights=pair_inter[~gt_eligible[pair_gt]], minlength=len(pred_class)
    )
    ignore_fraction = (pred_void + small_inter) / np.maximum(pred_size, 1)

    stats = InstanceMatchStats.empty(num_classes, num_overlaps)
    stats.has_gt = np.bincount(gt_class[gt_eligible], minlength=num_classes) > 0
    stats.has_pred = np.bincount(pred_class, minlength=num_classes) > 0

    # Candidate predictions of each eligible GT, in prediction order (pairs are sorted by prediction).
    order = np.argsort(pair_gt, kind="stable")
    candidates_of_gt = (
        np.split(order, np.cumsum(np.bincount(pair_gt, minlength=num_gt))[:-1]) if num_gt else []
    )
    eligible_gts = np.flatnonzero(gt_eligible)

    ex_class: list[int] = []
    ex_overlap: list[int] = []
    ex_true: list[bool] = []
    ex_score: list[float] = []
    for oi, threshold in enumerate(overlaps):
        visited = np.zeros(len(pred_class), bool)
        above = pair_iou > threshold
        for g in eligible_gts:
            best = -np.inf
            matched = False
            for pair in candidates_of_gt[g]:
                p = pair_pred[pair]
                if visited[p] or not above[pair]:
                    continue
                score = float(pred_score[p])
                if matched:
                    ex_class.append(int(gt_class[g]))
                    ex_overlap.append(oi)
                    ex_true.append(False)
                    ex_score.append(min(best, score))
                    best = max(best, score)
                else:
                    matched = True
                    best = score
                    visited[p] = True
            if matched:
                ex_class.append(int(gt_class[g]))
                ex_overlap.append(oi)
                ex_true.append(True)
                ex_score.append(best)
            else:
                stats.hard_false_negatives[gt_class[g], oi] += 1
        overlaps_some_gt = np.zeros(len(pred_class), bool)
        overlaps_some_gt[pair_pred[above]] = True
        false_positive = ~overlaps_some_gt & (ignore_fraction <= threshold)
        fp_idx = np.flatnonzero(false_positive)
        ex_class.extend(pred_class[fp_idx].tolist())
        ex_overlap.extend([oi] * len(fp_idx))
        ex_true.extend([False] * len(fp_idx))
        ex_score.extend(pred_score[fp_idx].tolist())

    stats.example_class = np.asarray(ex_class, np.int64)
    stats.example_overlap = np.asarray(ex_overlap, np.int64)
    stats.example_true = np.asarray(ex_true, bool)
    stats.example_score = np.asarray(ex_score, np.float64)
    return stats


def average_precision(is_true: np.ndarray, scores: np.ndarray, hard_false_negatives: int) -> float:
    """Official non-interpolated AP of one (class, threshold).

    With unique scores u_1 < ... < u_K: TP_k / FP_k = true / false examples with score >= u_k,
    FN_k = true examples below u_k + hard FNs; P_k = TP_k/(TP_k+FP_k), R_k = TP_k/(TP_k+FN_k), then an
    artificial point P_{K+1} = 1, R_{K+1} = 0, and AP = sum_k P_k (R_{k-1} - R_{k+1}) / 2 with
    R_0 := R_1 and R_{K+2} := 0. Returns 0.0 when there is no example (the official code crashes).
    is_true (E,) bool, scores (E,) float.
    """
    if len(scores) == 0:
        return 0.0
    order = np.argsort(scores)
    sorted_scores = scores[order]
    true_cumsum = np.cumsum(is_true[order].astype(np.float64))
    _, first_index = np.unique(sorted_scores, return_index=True)
    num_examples = len(sorted_scores)
    num_true = true_cumsum[-1]
    true_before = np.where(first_index > 0, true_cumsum[first_index - 1], 0.0)
    tp = num_true - true_before
    fp = num_examples - first_index - tp
    fn = true_before + hard_false_negatives
    precision = np.append(tp / (tp + fp), 1.0)
    recall = np.append(tp / (tp + fn), 0.0)
    recall_padded = np.concatenate([recall[:1], recall, [0.0]])
    step_widths = 0.5 * recall_padded[:-2] - 0.5 * recall_padded[2:]
    return float(np.dot(precision, step_widths))


def ap_matrix(stats: InstanceMatchStats) -> np.ndarray:
    """AP per (class, overlap), shape (C, T): NaN without GT, 0 with GT but no prediction."""
    num_classes, num_overlaps = stats.hard_false_negatives.shape
    result = np.full((num_classes, num_overlaps), np.nan)
    for ci in range(num_classes):
        if not stats.has_gt[ci]:
            continue
        for oi in range(num_overlaps):
            if not stats.has_pred[ci]:
                result[ci, oi] = 0.0
                continue
            sel = (stats.example_class == ci) & (stats.example_overlap == oi)
            result[ci, oi] = average_precision(
                stats.example_true[sel], stats.example_score[sel], int(stats.hard_false_negatives[ci, oi])
            )
    return result


@dataclass
class InstanceAPResult:
    """AP numbers in [0, 1]; NaN where undefined. `per_class_*` are dicts class name -> value."""

    ap: float
    ap50: float
    ap25: float
    per_class_ap: dict[str, float]
    per_class_ap50: dict[str, float]
    per_class_ap25: dict[str, float]
    ap_per_overlap: np.ndarray  # (C, T)
    overlaps: tuple[float, ...]


def _nanmean(values: np.ndarray) -> float:
    values = np.asarray(values, np.float64)
    finite = values[~np.isnan(values)]
    return float(finite.mean()) if len(finite) else float("nan")


def summarize(stats: InstanceMatchStats, spec: InstanceEvalSpec | None = None) -> InstanceAPResult:
    """Official averages: AP_c = mean over thresholds != 0.25 (NaN propagates), AP50_c / AP25_c at 0.5 /
    0.25; the overall AP / AP50 / AP25 are nanmeans over classes (AP over the whole C x 9 matrix)."""
    spec = spec or InstanceEvalSpec()
    overlaps = np.asarray(spec.overlaps)
    aps = ap_matrix(stats)
    not25 = ~np.isclose(overlaps, 0.25)
    at50 = np.isclose(overlaps, 0.5)
    at25 = np.isclose(overlaps, 0.25)
    per_ap = aps[:, not25].mean(axis=1) if not25.any() else np.full(len(aps), np.nan)
    per_50 = aps[:, at50].mean(axis=1) if at50.any() else np.full(len(aps), np.nan)
    per_25 = aps[:, at25].mean(axis=1) if at25.any() else np.full(len(aps), np.nan)
    names = spec.class_names
    return InstanceAPResult(
        ap=_nanmean(aps[:, not25]),
        ap50=_nanmean(aps[:, at50]),
        ap25=_nanmean(aps[:, at25]),
        per_class_ap={n: float(v) for n, v in zip(names, per_ap)},
        per_class_ap50={n: float(v) for n, v in zip(names, per_50)},
        per_class_ap25={n: float(v) for n, v in zip(names, per_25)},
        ap_per_overlap=aps,
        overlaps=tuple(spec.overlaps),
    )


def class_agnostic_spec(spec: InstanceEvalSpec, num_instances: int = 0) -> InstanceEvalSpec:
    """Single-class spec for the class-agnostic variant (label 1, divisor large enough for all ids)."""
    divisor = max(spec.label_divisor, 10 ** len(str(max(num_instances, 1))))
    return InstanceEvalSpec(
        class_ids=(1,), class_names=("instance",), overlaps=spec.overlaps,
        min_region_size=spec.min_region_size, label_divisor=divisor,
    )  # fmt: skip


def to_class_agnostic(
    gt_ids: np.ndarray, pred_labels: np.ndarray, spec: InstanceEvalSpec | None = None
) -> tuple[np.ndarray, np.ndarray, InstanceEvalSpec]:
    """Relabel for class-agnostic AP: every GT instance of an evaluated class becomes its own instance
    of one class (ids renumbered 1, 2, ... in ascending original id), every other vertex becomes void
    (0), and every prediction gets that class. Returns (gt_ids (V,), pred_labels (P,), spec)."""
    spec = spec or InstanceEvalSpec()
    gt_ids = np.asarray(gt_ids, np.int64)
    unique_ids, inverse = np.unique(gt_ids, return_inverse=True)
    is_instance = (unique_ids != 0) & np.isin(unique_ids // spec.label_divisor, spec.class_ids)
    agn = class_agnostic_spec(spec, int(is_instance.sum()))
    new_ids = np.zeros(len(unique_ids), np.int64)
    new_ids[is_instance] = agn.label_divisor + np.arange(1, int(is_instance.sum()) + 1)
    new_pred_labels = np.full(np.asarray(pred_labels).shape, agn.class_ids[0], np.int64)
    return new_ids[inverse.reshape(gt_ids.shape)], new_pred_labels, agn


def evaluate_scenes(
    scenes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    spec: InstanceEvalSpec | None = None,
    class_agnostic: bool = False,
) -> InstanceAPResult:
    """Pool scenes `(gt_ids (V,), pred_masks (P, V), pred_labels (P,), pred_scores (P,))`; summarise."""
    spec = spec or InstanceEvalSpec()
    parts = []
    used_spec = class_agnostic_spec(spec) if class_agnostic else spec
    for gt_ids, masks, labels, scores in scenes:
        if class_agnostic:
            gt_ids, labels, scene_spec = to_class_agnostic(gt_ids, labels, spec)
            parts.append(match_scene(gt_ids, masks, labels, scores, scene_spec))
        else:
            parts.append(match_scene(gt_ids, masks, labels, scores, used_spec))
    if not parts:
        parts = [InstanceMatchStats.empty(len(used_spec.class_ids), len(used_spec.overlaps))]
    return summarize(InstanceMatchStats.merge(parts), used_spec)
