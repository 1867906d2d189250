"""PanSt3R's panoptic post-processing (official `engine/postprocess.py`): v1, v2 and QUBO merging.

All three take the class logits (Q, C), the per-view mask logits [v] (Q, h_v, w_v) and the view
sizes [(H_v, W_v)]; masks go through sigmoid and bilinear resize to each view's size (QUBO: zero
padded to the largest (H, W) of the call, the padding takes part in its areas, as official; the
standard method streams over chunks of queries instead of holding every query's full-size mask). Segment
ids are shared by all views (one query = one id everywhere): the output is multi-view consistent.

* `panoptic_standard` (v2: mask 0.25, overlap 0.5, 2 iterations; v1: 0.5, 0.8, 1): queries with
  max sigmoid score > cls_threshold, each pixel to the query with the highest score x probability,
  a query becomes a segment if its won pixels with probability >= mask_threshold are non-empty and
  cover >= overlap_threshold of its probability >= 0.5 area; repeated on the survivors. Every class
  is a "thing" (no stuff merging), as official.
* `panoptic_qubo`: select queries by simulated annealing on xᵀWx + 1e-3 mean(x) (W: soft areas on
  the diagonal, -(1 + penalty)/2 soft overlaps elsewhere, normalised, negated), 20 restarts x 10000
  single-bit flips, temperature 0.5 -> 1e-4; pixels to the selected query of highest probability;
  segments with class probability x mean confidence < 0.01 dropped. Seeded: a
  `numpy.random.RandomState(seed)` replaces the official global legacy RNG (same draws as
  `np.random.seed(seed)` before the official call). As official, a segment's `query_id` is its index
  among the selected queries, and padded pixels count in its area and mean confidence.

Returns `PanopticResult`: pan[v] (H_v, W_v) int32 ids (0 = void), conf[v] (H_v, W_v) float32,
segments [{"id", "query_id", "category_id", ...}].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

STANDARD = {
    "standard_v1": dict(mask_threshold=0.5, overlap_threshold=0.8, niters=1),
    "standard_v2": dict(mask_threshold=0.25, overlap_threshold=0.5, niters=2),
}


@dataclass
class PanopticResult:
    """selected: QUBO only, the query indices the annealing kept (a segment's official `query_id`
    indexes this list)."""

    pan: list[torch.Tensor]
    conf: list[torch.Tensor]
    segments: list[dict] = field(default_factory=list)
    selected: list[int] = field(default_factory=list)


# queries resized at once in the streaming pass: about 2 M probabilities (8 MB) per chunk. Only
# views of >= 2^16 pixels are chunked: there a chunk's resize equals the all-query resize bit for
# bit (measured at many shapes, 1 and 2 threads); on small views torch's bilinear kernel rounds
# differently with the number of planes, and all queries at once are cheap anyway
_CHUNK_PIXELS = 1 << 21
_CHUNK_MIN_VIEW_PIXELS = 1 << 16


def _view_probabilities(masks: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """masks (K, h, w) logits -> (K, H, W) sigmoid probabilities resized bilinearly to `size`."""
    h, w = int(size[0]), int(size[1])
    return F.interpolate(masks[None].float().sigmoid(), size=(h, w), mode="bilinear", align_corners=False)[0]


def _probabilities(masks: Sequence[torch.Tensor], sizes: Sequence[tuple[int, int]]) -> torch.Tensor:
    """-> (Q, V, H_max, W_max) sigmoid probabilities resized per view, zero padded (QUBO)."""
    H = max(int(s[0]) for s in sizes)
    W = max(int(s[1]) for s in sizes)
    out = torch.zeros(masks[0].shape[0], len(masks), H, W)
    for v, (m, (h, w)) in enumerate(zip(masks, sizes)):
        out[:, v, : int(h), : int(w)] = _view_probabilities(m, (h, w))
    return out


def _crop(t: torch.Tensor, sizes) -> list[torch.Tensor]:
    return [t[v, : int(h), : int(w)].contiguous() for v, (h, w) in enumerate(sizes)]


@dataclass
class _Winners:
    """Per view: winner[v] (H_v, W_v) int64 index of the query with the highest score x probability
    (first one on ties, as argmax), won[v] its probability; large (K,) count of probability >= 0.5."""

    winner: list[torch.Tensor]
    won: list[torch.Tensor]
    large: torch.Tensor


def _winners(scores: torch.Tensor, masks: Sequence[torch.Tensor], sizes) -> _Winners:
    """scores (K,), masks[v] (K, h_v, w_v) -> `_Winners`, in one pass over chunks of queries: the
    (K, V, H, W) probabilities are never held at once (official: all 200 queries at full size)."""
    K = len(scores)
    large = torch.zeros(K, dtype=torch.int64)
    winners, wons = [], []
    for m, (h, w) in zip(masks, sizes):
        pixels = int(h) * int(w)
        step = max(1, _CHUNK_PIXELS // pixels) if pixels >= _CHUNK_MIN_VIEW_PIXELS else K
        best = torch.full((int(h), int(w)), -float("inf"))
        winner = torch.zeros((int(h), int(w)), dtype=torch.int64)
        won = torch.zeros((int(h), int(w)))
        for a in range(0, K, step):
            prob = _view_probabilities(m[a : a + step], (h, w))
            large[a : a + step] += (prob >= 0.5).flatten(1).sum(1)
            top, index = (scores[a : a + step].view(-1, 1, 1) * prob).max(0)
            better = top > best  # strict: an earlier query keeps a tie, as argmax over all of them
            best = torch.where(better, top, best)
            winner = torch.where(better, index + a, winner)
            won = torch.where(better, prob.gather(0, index[None])[0], won)
        winners.append(winner)
        wons.append(won)
    return _Winners(winners, wons, large)


@torch.no_grad()
def panoptic_standard(
    logits: torch.Tensor,
    masks: Sequence[torch.Tensor],
    sizes: Sequence[tuple[int, int]],
    cls_threshold: float = 0.1,
    mask_threshold: float = 0.25,
    overlap_threshold: float = 0.5,
    niters: int = 2,
    void_confidence: float = 0.1,
    temperature: float | None = None,
) -> PanopticResult:
    """Official `panoptic_inference_v2` (v1 = mask 0.5, overlap 0.8, niters 1), sigmoid label mode."""
    cls = logits.float().sigmoid()
    scores, labels = cls.max(-1)
    keep = scores > cls_threshold
    if temperature is not None:
        scores, labels = F.softmax(cls / temperature, dim=-1).max(-1)
    # the queries still in the race, as indices into the logits
    current = torch.arange(len(keep))[keep]
    views = [(int(h), int(w)) for h, w in sizes]
    pan = [torch.zeros(v, dtype=torch.int32) for v in views]
    conf = [torch.full(v, void_confidence) for v in views]
    segments: list[dict] = []
    for _ in range(niters):
        if len(current) == 0:  # the previous iteration selected nothing: its maps are all void
            break
        # official: a Python loop over the queries, one full-size pass each; every pixel has one
        # winner, so the per-query areas are one bincount and the painting one gather (same result)
        race = _winners(scores[current], [m[current] for m in masks], views)
        painted = [won >= mask_threshold for won in race.won]
        area = sum(torch.bincount(w[p], minlength=len(current)) for w, p in zip(race.winner, painted))
        ratio = area.double() / race.large.clamp_min(1).double()  # float64, as the official Python division
        chosen = (area > 0) & (race.large > 0) & ~(ratio < overlap_threshold)
        selected = chosen.nonzero()[:, 0]
        ids = torch.zeros(len(current), dtype=torch.int32)
        ids[selected] = torch.arange(1, len(selected) + 1, dtype=torch.int32)
        labelled = [ids[w] for w in race.winner]
        painted = [p & (i > 0) for p, i in zip(painted, labelled)]
        pan = [torch.where(p, i, 0) for p, i in zip(painted, labelled)]
        conf = [torch.where(p, won, void_confidence) for p, won in zip(painted, race.won)]
        segments = [
            {"id": i + 1, "query_id": int(current[k]), "category_id": int(labels[current[k]])}
            for i, k in enumerate(selected.tolist())
        ]
        current = current[selected]
    return PanopticResult(pan, conf, segments)


def qubo_weights(probs: torch.Tensor, penalty: float = 1.0) -> np.ndarray:
    """probs (Q, V, H, W) -> W (Q, Q) float32 (official `weight_from_masks`, min_cls_prob 0, cutoff 0)."""
    n, views, h, w = probs.shape
    flat = probs.reshape(n, -1)
    W = torch.diag(flat.sum(dim=1))
    for i in range(1, n):
        overlap = torch.minimum(flat[i][None], flat[:i]).sum(dim=1)
        overlap = F.threshold(overlap, 0, 0)
        W[i, :i] = W[:i, i] = -(1 + penalty) * overlap / 2
    W /= h * w
    W /= views
    return -W.numpy()


def solve_qubo(
    W: np.ndarray,
    rng: np.random.RandomState,
    num_iters: int = 10000,
    T0: float = 0.5,
    T_end: float = 1e-4,
    lambda_reg: float = 1e-3,
    redo: int = 20,
) -> tuple[np.ndarray, float]:
    """Simulated annealing of x^T W x + lambda_reg * mean(x) over binary x (official draws and order)."""

    def energy(x: np.ndarray) -> float:
        return x.dot(W).dot(x) + lambda_reg * x.mean()

    cooling = (T_end / T0) ** (1 / num_iters)
    n = W.shape[0]
    best_x, best_e = None, float("inf")
    for _ in range(redo):
        x = rng.randint(0, 2, size=n)
        run_best_x, run_best_e = np.copy(x), energy(x)
        current = run_best_e
        T = T0
        for _ in range(num_iters):
            j = rng.randint(n)
            x[j] = 1 - x[j]  # flipped in place, flipped back when rejected (no copy per step)
            new_e = energy(x)
            delta = new_e - current
            if delta < 0 or rng.rand() < np.exp(-delta / T):
                current = new_e
                if current < run_best_e:
                    run_best_e, run_best_x = current, np.copy(x)
            else:
                x[j] = 1 - x[j]
            T *= cooling
        if run_best_e < best_e:
            best_e, best_x = run_best_e, run_best_x
    return best_x, best_e


@torch.no_grad()
def panoptic_qubo(
    logits: torch.Tensor,
    masks: Sequence[torch.Tensor],
    sizes: Sequence[tuple[int, int]],
    seed: int = 0,
    num_redo: int = 20,
    prob_threshold: float = 0.01,
    temperature: float | None = None,
) -> PanopticResult:
    """Official `panoptic_inference_qubo` (sigmoid label mode), seeded."""
    probs = _probabilities(masks, sizes)
    cls = logits.float().sigmoid()
    if temperature is not None:
        cls = F.softmax(cls.sigmoid() / temperature, dim=-1)  # (sic: official applies sigmoid twice)
    W = qubo_weights(probs)
    with np.errstate(over="ignore"):
        solution, _ = solve_qubo(W, np.random.RandomState(seed), redo=num_redo)
    chosen = torch.from_numpy(solution).bool()
    cls_probs, cls_ids = cls[chosen].max(dim=1)
    conf, instance = probs[chosen].max(dim=0)
    pan = torch.zeros_like(instance)
    segments = []
    for inst in torch.unique(instance):
        where = instance == inst
        mask_conf = conf[where].mean()
        if cls_probs[inst] * mask_conf < prob_threshold:
            continue
        pan[where] = len(segments) + 1
        segments.append({
            "id": len(segments) + 1, "query_id": int(inst), "class_prob": float(cls_probs[inst]),
            "mask_conf": float(mask_conf), "category_id": int(cls_ids[inst]), "area": int(where.sum()),
        })  # fmt: skip
    return PanopticResult(_crop(pan, sizes), _crop(conf, sizes), segments, np.flatnonzero(solution).tolist())


def panoptic_postprocess(
    method: str, logits: torch.Tensor, masks, sizes, seed: int = 0, **kwargs
) -> PanopticResult:
    """method: "standard_v1", "standard_v2" or "qubo"; kwargs override the method's thresholds."""
    if method == "qubo":
        return panoptic_qubo(logits, masks, sizes, seed=seed, **kwargs)
    if method not in STANDARD:
        raise ValueError(f"unknown post-processing {method!r}; allowed: standard_v1, standard_v2, qubo")
    return panoptic_standard(logits, masks, sizes, **{**STANDARD[method], **kwargs})
