"""Depth metrics with median scaling, following IGGT's `DepthEvaluator` defaults (lifuguan/IGGT_official
@ bec6604e, `iggt/metrics.py`: alignment "median", clip (0.1, 100), dense predictions).

Per frame (`per_view_depth_metrics`):
1. pred is resized to the GT shape by nearest neighbour if shapes differ;
2. valid = gt > 0 (and finite); no valid pixel -> every metric NaN;
3. per-frame scale r = median(gt[valid]) / median(pred[valid]) (r = 1 if not finite); pred <- r * pred;
4. pred <- clip(pred, 0.1, 100);
5. AbsRel = 100 * mean |pred - gt| / gt, Inlier(<1.03) = 100 * mean [max(gt/pred, pred/gt) < 1.03] over valid
   pixels (a non-finite ratio is an outlier); sequence value = mean over frames of the finite
   per-frame values.
Multi-view depth (`multi_view_depth_metrics`, MVD) uses one scale for the whole sequence: the ratio of the
medians of all valid pixels of all frames pooled (our choice; the paper only says "median alignment on
the entire sequence"), then the per-frame metrics above without re-scaling, averaged over frames.
`gt_percentile_cut` optionally drops GT above its own q-th percentile per frame (IGGT's demo loader uses 99).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pano3d.geometry.arrays import nearest_resize

INLIER_THRESHOLD = 1.03
CLIP_RANGE = (0.1, 100.0)


@dataclass
class DepthMetrics:
    """Sequence-level values (percent) and per-frame values, shape (N,)."""

    abs_rel: float
    inlier_103: float
    per_frame_abs_rel: np.ndarray
    per_frame_inlier_103: np.ndarray
    scales: np.ndarray  # (N,) scale applied to each frame


def _prepare(
    gt: np.ndarray, pred: np.ndarray, gt_percentile_cut: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Float arrays of equal shape (N, H, W); GT set to 0 where invalid or above the percentile cut."""
    gt = np.array(gt, np.float64, ndmin=3)
    pred = np.array(pred, np.float64, ndmin=3)
    if gt.shape[0] != pred.shape[0]:
        raise ValueError(f"{gt.shape[0]} GT frames but {pred.shape[0]} predicted frames")
    if pred.shape[1:] != gt.shape[1:]:
        pred = np.stack([nearest_resize(p, gt.shape[1:]) for p in pred])
    gt = np.where(np.isfinite(gt) & (gt > 0), gt, 0.0)
    if gt_percentile_cut is not None:
        for frame in gt:
            valid = frame > 0
            if valid.any():
                frame[frame > np.percentile(frame[valid], gt_percentile_cut)] = 0.0
    return gt, pred


def _frame_errors(gt: np.ndarray, pred: np.ndarray, scale: float) -> tuple[float, float]:
    """AbsRel and inlier ratio (percent) of one frame (H, W) after scaling and clipping."""
    valid = gt > 0
    if not valid.any():
        return float("nan"), float("nan")
    p = np.clip(np.nan_to_num(pred[valid] * scale, nan=0.0), *CLIP_RANGE)
    g = gt[valid]
    abs_rel = 100.0 * float(np.mean(np.abs(p - g) / g))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(g / p, p / g)
    inlier = 100.0 * float(np.mean(np.isfinite(ratio) & (ratio > 0) & (ratio < INLIER_THRESHOLD)))
    return abs_rel, inlier


def _median_ratio(gt_values: np.ndarray, pred_values: np.ndarray) -> float:
    finite = np.isfinite(pred_values)
    if not finite.any():
        return 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = float(np.median(gt_values) / np.median(pred_values[finite]))
    return ratio if np.isfinite(ratio) else 1.0


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else float("nan")


def _collect(gt: np.ndarray, pred: np.ndarray, scales: np.ndarray) -> DepthMetrics:
    errors = np.array([_frame_errors(g, p, s) for g, p, s in zip(gt, pred, scales)]).reshape(-1, 2)
    return DepthMetrics(
        abs_rel=_finite_mean(errors[:, 0]),
        inlier_103=_finite_mean(errors[:, 1]),
        per_frame_abs_rel=errors[:, 0],
        per_frame_inlier_103=errors[:, 1],
        scales=scales,
    )


def per_view_depth_metrics(
    gt_depth: np.ndarray, pred_depth: np.ndarray, gt_percentile_cut: float | None = None
) -> DepthMetrics:
    """Per-frame median-scaled AbsRel / Inlier<1.03. gt_depth (N, H, W) m (0 = invalid), pred (N, h, w)."""
    gt, pred = _prepare(gt_depth, pred_depth, gt_percentile_cut)
    scales = np.array([_median_ratio(g[g > 0], p[g > 0]) if (g > 0).any() else 1.0 for g, p in zip(gt, pred)])
    return _collect(gt, pred, scales)


def multi_view_depth_metrics(
    gt_depth: np.ndarray, pred_depth: np.ndarray, gt_percentile_cut: float | None = None
) -> DepthMetrics:
    """MVD: one median scale for the whole sequence (pooled valid pixels), then per-frame metrics."""
    gt, pred = _prepare(gt_depth, pred_depth, gt_percentile_cut)
    valid = gt > 0
    scale = _median_ratio(gt[valid], pred[valid]) if valid.any() else 1.0
    return _collect(gt, pred, np.full(len(gt), scale))
