"""Does the confidence rank points by their error? Sparsification curves and AUROC.

Per scene, for every predicted point with a finite GT point:
- error = || aligned predicted point - GT point || / GT depth (relative 3D error after the IGGT
  protocol's Sim(3) alignment), the error a user filtering the exported cloud cares about;
- sparsification curve: the mean error of the points kept after removing the fraction q of
  least-confident points, for q in `FRACTIONS`; the oracle curve removes the largest errors first;
- AUSE = mean over q of (confidence curve - oracle curve) (0 = perfect ranking), AURG = mean over
  q of (curve at q = 0 - confidence curve) (> 0: filtering by confidence helps, 0: no better than
  random removal, < 0: it removes good points);
- AUROC of the confidence for "error below the scene's median error" (0.5 = no information);
- the confidence value at each q (what `--min-confidence` must be to remove that fraction).

    stats = confidence_ranking(errors, confidence)     # per scene, JSON-able
    summary = aggregate_confidence([stats, ...])       # the report's block
"""

from __future__ import annotations

import numpy as np

FRACTIONS = tuple(round(0.1 * i, 1) for i in range(10))
MAX_POINTS = 200_000


def average_ranks(values: np.ndarray) -> np.ndarray:
    """(n,) -> (n,) ranks 1..n, ties sharing their mean rank (scipy.stats.rankdata's "average").

    Written out because importing scipy.stats costs ~0.5 s of every `pano3d eval` / `demo` start.
    """
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    starts = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))
    ends = np.append(starts[1:], len(values))
    ranks = np.empty(len(values), np.float64)
    ranks[order] = np.repeat((starts + ends + 1) / 2, ends - starts)
    return ranks


def _kept_means(errors_in_removal_order: np.ndarray) -> list[float]:
    """Mean of what is left after removing the first q * n values, for q in FRACTIONS."""
    n = len(errors_in_removal_order)
    tail_sums = np.cumsum(errors_in_removal_order[::-1])[::-1]  # sum of elements i..n-1
    out = []
    for q in FRACTIONS:
        start = min(int(round(q * n)), n - 1)
        out.append(float(tail_sums[start] / (n - start)))
    return out


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `scores` for the boolean labels `positive` (Mann-Whitney U,
    ties counted half); NaN when one class is empty."""
    n_pos = int(positive.sum())
    n_neg = len(positive) - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = average_ranks(scores)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def confidence_ranking(errors: np.ndarray, confidence: np.ndarray, seed: int = 0) -> dict | None:
    """errors, confidence: (P,) per point (non-finite entries are dropped). At most `MAX_POINTS`
    points are used (a seeded subsample). None when fewer than 10 points remain."""
    errors, confidence = np.asarray(errors, np.float64).ravel(), np.asarray(confidence, np.float64).ravel()
    keep = np.isfinite(errors) & np.isfinite(confidence)
    errors, confidence = errors[keep], confidence[keep]
    if len(errors) < 10:
        return None
    if len(errors) > MAX_POINTS:
        pick = np.random.default_rng(seed).choice(len(errors), MAX_POINTS, replace=False)
        errors, confidence = errors[pick], confidence[pick]
    by_confidence = errors[np.argsort(confidence, kind="stable")]
    by_error = np.sort(errors)[::-1]
    curve, oracle = _kept_means(by_confidence), _kept_means(by_error)
    return {
        "points": int(len(errors)),
        "curve": curve,
        "oracle": oracle,
        "ause": float(np.mean(np.subtract(curve, oracle))),
        "aurg": float(np.mean(curve[0] - np.asarray(curve))),
        "auroc": auroc(confidence, errors < np.median(errors)),
        "thresholds": [float(np.quantile(confidence, q)) for q in FRACTIONS],
    }


def aggregate_confidence(stats: list[dict]) -> dict:
    """Mean over scenes of the curves, AUSE, AURG and AUROC; median over scenes of the thresholds."""
    stats = [s for s in stats if s]
    if not stats:
        return {}

    def mean_of(key: str) -> float:
        values = np.asarray([s[key] for s in stats], np.float64)
        values = values[np.isfinite(values)]
        return float(values.mean()) if len(values) else float("nan")

    return {
        "fractions": list(FRACTIONS),
        "curve": np.mean([s["curve"] for s in stats], axis=0).tolist(),
        "oracle": np.mean([s["oracle"] for s in stats], axis=0).tolist(),
        "ause": mean_of("ause"),
        "aurg": mean_of("aurg"),
        "auroc": mean_of("auroc"),
        "thresholds": np.median([s["thresholds"] for s in stats], axis=0).tolist(),
        "scenes": len(stats),
    }
