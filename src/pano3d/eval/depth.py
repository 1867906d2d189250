"""Depth metrics with median scaling, equal to IGGT's `DepthEvaluator` defaults (lifuguan/IGGT_official
@ bec6604e, `iggt/metrics.py`: alignment "median", clip (0.1, 100), dense predictions).

Per frame (`per_view_depth_metrics`):
1. pred is resized to the GT shape by nearest neighbour if shapes differ;
2. optional GT cut (`gt_percentile_cut`, IGGT's demo loader uses 99, `threshold_depth_map`): the q-th
   percentile is taken with `nanpercentile` over the *whole* map, invalid zeros included
   (`percentile_over="map"`, IGGT) or over the valid pixels only (`"valid"`); GT above it becomes 0 when the
   threshold is > 0;
3. valid = gt > 0; no valid pixel -> every metric NaN and scale NaN;
4. per-frame scale r = median(gt[valid]) / median(pred[valid]) (r = 1 if not finite); pred <- clip(r * pred,
   0.1, 100);
5. AbsRel = 100 * mean |pred - gt| / gt, Inlier(<1.03) = 100 * mean [0 < max(gt/pred, pred/gt) < 1.03] over
   valid pixels, delta_1.25 = 100 * mean [max(gt/pred, pred/gt) < 1.25] over the valid pixels whose ratio
   is finite; sequence value = mean over frames of the finite per-frame values.

Non-finite values (`nonfinite`):
* "iggt" (default, reproduces IGGT): +inf GT is valid (it adds 0 to AbsRel and is an outlier); a NaN
  prediction makes the median NaN, so the frame keeps scale 1, and a NaN pixel adds 0 to AbsRel, is an
  outlier for the inlier ratio and is skipped by delta; +inf predictions that make the median infinite give
  scale 0 (finite), so every pixel is clipped to 0.1 and the +inf ones become NaN (0 error).
* "strict" (our deviation): non-finite GT is invalid; the scale is the median over finite predictions; a
  NaN prediction scores as 0 -> clipped to 0.1 (a large error), +inf as 100. Use it when a model can
  emit NaN: IGGT's rule rewards NaN pixels with zero error (docs/evaluation.md).
Multi-view depth (`multi_view_depth_metrics`, MVD) uses one scale for the whole sequence: the ratio of the
medians of all valid pixels of all frames pooled (our choice; the paper only says "median alignment on
the entire sequence"), then the per-frame metrics above without re-scaling, averaged over frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from pano3d.geometry.arrays import nearest_resize

INLIER_THRESHOLD = 1.03
DELTA_THRESHOLD = 1.25
CLIP_RANGE = (0.1, 100.0)
NONFINITE_MODES = ("iggt", "strict")
PERCENTILE_MODES = ("map", "valid")


@dataclass
class DepthMetrics:
    """Sequence-level values (percent) and per-frame values, shape (N,)."""

    abs_rel: float
    inlier_103: float
    per_frame_abs_rel: np.ndarray
    per_frame_inlier_103: np.ndarray
    scales: np.ndarray  # (N,) scale applied to each frame (NaN for a frame without valid GT)
    delta_125: float = float("nan")
    per_frame_delta_125: np.ndarray | None = None


def _percentile_cut(frame: np.ndarray, q: float, over: str) -> None:
    """In place: GT above its q-th percentile -> 0 (only when the threshold is > 0, as IGGT)."""
    values = frame if over == "map" else frame[frame > 0]
    if values.size == 0 or q <= 0:
        return
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN map -> NaN threshold -> no cut
        threshold = np.nanpercentile(values, q)
    if threshold > 0:
        frame[frame > threshold] = 0.0


def _prepare(
    gt: np.ndarray, pred: np.ndarray, gt_percentile_cut: float | None, over: str, nonfinite: str
) -> tuple[np.ndarray, np.ndarray]:
    """Float arrays of equal shape (N, H, W); GT <= 0 (or NaN) where invalid or above the percentile cut."""
    if nonfinite not in NONFINITE_MODES:
        raise ValueError(f"nonfinite must be one of {NONFINITE_MODES}, got {nonfinite!r}")
    if over not in PERCENTILE_MODES:
        raise ValueError(f"percentile_over must be one of {PERCENTILE_MODES}, got {over!r}")
    gt = np.array(gt, np.float64, ndmin=3)
    pred = np.array(pred, np.float64, ndmin=3)
    if gt.shape[0] != pred.shape[0]:
        raise ValueError(f"{gt.shape[0]} GT frames but {pred.shape[0]} predicted frames")
    if pred.shape[1:] != gt.shape[1:]:
        pred = np.stack([nearest_resize(p, gt.shape[1:]) for p in pred])
    if nonfinite == "strict":
        gt = np.where(np.isfinite(gt) & (gt > 0), gt, 0.0)
    if gt_percentile_cut is not None:
        for frame in gt:
            _percentile_cut(frame, gt_percentile_cut, over)
    return gt, pred


def _frame_errors(gt: np.ndarray, pred: np.ndarray, scale: float, nonfinite: str) -> tuple[float, ...]:
    """AbsRel, inlier ratio and delta_1.25 (percent) of one frame (H, W) after scaling and clipping."""
    valid = gt > 0
    if not valid.any():
        return float("nan"), float("nan"), float("nan")
    with np.errstate(invalid="ignore"):  # inf * 0 (IGGT's scale 0 when the median is infinite) is NaN
        p = pred[valid] * scale
    if nonfinite == "strict":
        p = np.nan_to_num(p, nan=0.0)
    p = np.clip(p, *CLIP_RANGE)
    g = gt[valid]
    with np.errstate(divide="ignore", invalid="ignore"):
        abs_rel = 100.0 * float(np.mean(np.nan_to_num(np.abs(p - g) / g, nan=0.0, posinf=0.0, neginf=0.0)))
        ratio = np.maximum(g / p, p / g)
    # NaN ratios (NaN prediction) are outliers for the inlier ratio and skipped by delta, as in IGGT
    inlier = 100.0 * float(np.mean(np.isfinite(ratio) & (ratio > 0) & (ratio < INLIER_THRESHOLD)))
    finite = ratio[np.isfinite(ratio)]
    delta = 100.0 * float(np.mean(finite < DELTA_THRESHOLD)) if len(finite) else float("nan")
    return abs_rel, inlier, delta


def _median_ratio(gt_values: np.ndarray, pred_values: np.ndarray, nonfinite: str) -> float:
    if nonfinite == "strict":
        pred_values = pred_values[np.isfinite(pred_values)]
    if len(gt_values) == 0:
        return float("nan")
    if len(pred_values) == 0:
        return 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = float(np.median(gt_values) / np.median(pred_values))
    return ratio if np.isfinite(ratio) else 1.0


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else float("nan")


def _collect(gt: np.ndarray, pred: np.ndarray, scales: np.ndarray, nonfinite: str) -> DepthMetrics:
    errors = np.array(
        [_frame_errors(g, p, s, nonfinite) for g, p, s in zip(gt, pred, scales)], np.float64
    ).reshape(-1, 3)
    return DepthMetrics(
        abs_rel=_finite_mean(errors[:, 0]),
        inlier_103=_finite_mean(errors[:, 1]),
        per_frame_abs_rel=errors[:, 0],
        per_frame_inlier_103=errors[:, 1],
        scales=scales,
        delta_125=_finite_mean(errors[:, 2]),
        per_frame_delta_125=errors[:, 2],
    )


def depth_metrics(
    gt_depth: np.ndarray,
    pred_depth: np.ndarray,
    gt_percentile_cut: float | None = None,
    percentile_over: str = "map",
    nonfinite: str = "iggt",
    scale: str = "per_view",
) -> DepthMetrics:
    """Median-scaled AbsRel / Inlier<1.03 / delta<1.25 per frame. gt_depth (N, H, W) m (<= 0 = invalid),
    pred (N, h, w). scale: "per_view" (one median ratio per frame) or "sequence" (MVD: one ratio of the
    pooled valid pixels of all frames). Other options: module docstring."""
    gt, pred = _prepare(gt_depth, pred_depth, gt_percentile_cut, percentile_over, nonfinite)
    if scale == "per_view":
        ratios = [_median_ratio(g[g > 0], p[g > 0], nonfinite) for g, p in zip(gt, pred)]
        scales = np.array(ratios, np.float64)
    elif scale == "sequence":
        valid = gt > 0
        scales = np.full(len(gt), _median_ratio(gt[valid], pred[valid], nonfinite))
    else:
        raise ValueError(f"scale must be 'per_view' or 'sequence', got {scale!r}")
    return _collect(gt, pred, scales, nonfinite)


def per_view_depth_metrics(gt_depth: np.ndarray, pred_depth: np.ndarray, *options, **named) -> DepthMetrics:
    """`depth_metrics` with one median scale per frame (the options of `depth_metrics`)."""
    return depth_metrics(gt_depth, pred_depth, *options, **named, scale="per_view")


def multi_view_depth_metrics(gt_depth: np.ndarray, pred_depth: np.ndarray, *options, **named) -> DepthMetrics:
    """MVD: `depth_metrics` with one median scale for the whole sequence (pooled valid pixels)."""
    return depth_metrics(gt_depth, pred_depth, *options, **named, scale="sequence")
