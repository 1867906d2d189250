"""Hungarian matching of K queries to M sequence-level targets (Mask2Former's matcher over views).

cost(k, m) = w_cls * (-p_k(label_m)) + w_bce * BCE(mask_k, mask_m) + w_dice * dice(mask_k, mask_m),
with the mask terms evaluated on random points shared by all masks, drawn uniformly over
(view, y, x) of the whole sequence. Points that touch invalid pixels are dropped. Everything is
computed in float32 with autocast off, then solved exactly with scipy's `linear_sum_assignment`.

With M > K only K targets can be matched: the solver picks the K targets of the minimum-cost
assignment and the remaining M - K targets stay unmatched (they get no mask loss; the class loss
still sees all K queries as matched).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from pano3d.errors import NonFiniteError
from pano3d.losses.point_sampling import point_sample_views, sample_uniform_points, valid_point_weights
from pano3d.losses.targets import Targets

MatchIndices = tuple[torch.Tensor, torch.Tensor]  # (query indices (L,), target indices (L,)) int64


def check_finite(name: str, tensor: torch.Tensor, layer: str) -> None:
    """Raise NonFiniteError naming the decoder layer when `tensor` holds NaN / inf."""
    if not bool(torch.isfinite(tensor).all()):
        bad = int((~torch.isfinite(tensor)).sum())
        raise NonFiniteError(
            f"decoder layer {layer}: {bad} non-finite value(s) (NaN/inf) in {name} {tuple(tensor.shape)}; "
            "training diverged or the input is corrupt (lower the learning rate or check the data)"
        )


def class_probabilities(class_logits: torch.Tensor) -> torch.Tensor:
    """Softmax class probabilities (K, C+1) from (K, C+1) logits or (S, K, C+1) logits of S phases
    supervised jointly (averaged over the phases)."""
    probs = class_logits.float().softmax(dim=-1)
    return probs.mean(dim=0) if probs.dim() == 3 else probs


def pairwise_bce(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean BCE-with-logits of every prediction row against every target row.

    logits (K, P), targets (M, P) in [0, 1] -> (K, M).
    """
    num_points = max(logits.shape[1], 1)
    positive = F.softplus(-logits)  # -log(sigmoid(x))
    negative = F.softplus(logits)  # -log(1 - sigmoid(x))
    return (positive @ targets.T + negative @ (1 - targets).T) / num_points


def pairwise_dice(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Dice loss 1 - (2|s t| + 1) / (|s| + |t| + 1) of every row pair: (K, P), (M, P) -> (K, M)."""
    probs = logits.sigmoid()
    numerator = 2 * probs @ targets.T
    denominator = probs.sum(dim=1)[:, None] + targets.sum(dim=1)[None, :]
    return 1 - (numerator + 1) / (denominator + 1)


def solve_assignment(cost: torch.Tensor) -> MatchIndices:
    """Minimum-cost assignment of a (K, M) matrix: min(K, M) pairs, sorted by query index.

    NaN / inf costs raise NonFiniteError (scipy would fail with an unclear 'infeasible' error).
    """
    if cost.dim() != 2:
        raise ValueError(f"cost must be a (K, M) matrix, got shape {tuple(cost.shape)}")
    check_finite("matching cost", cost, "assignment")
    rows, cols = linear_sum_assignment(cost.detach().cpu().double().numpy())
    return torch.as_tensor(rows, dtype=torch.int64), torch.as_tensor(cols, dtype=torch.int64)


class HungarianMatcher:
    """Matches queries to targets for every sequence of a batch."""

    def __init__(
        self,
        class_weight: float = 2.0,
        bce_weight: float = 5.0,
        dice_weight: float = 2.0,
        num_points: int = 12544,
    ) -> None:
        self.class_weight = class_weight
        self.bce_weight = bce_weight
        self.dice_weight = dice_weight
        self.num_points = num_points

    @torch.no_grad()
    def cost_matrix(
        self,
        class_logits: torch.Tensor,
        mask_logits: torch.Tensor,
        targets: Targets,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Matching cost of one sequence.

        class_logits: (K, C+1) or (S, K, C+1); mask_logits: (K, N, h, w). Returns (K, M) float32.
        """
        device = mask_logits.device
        with torch.autocast(device_type=device.type, enabled=False):
            labels = targets.labels.to(device)
            cost = -class_probabilities(class_logits)[:, labels] * self.class_weight
            if targets.num_targets == 0:
                return cost
            views, coords = sample_uniform_points(
                self.num_points, mask_logits.shape[1], (), generator, device
            )
            keep = valid_point_weights(targets.valid.to(device), views, coords)[0] > 0
            views, coords = views[keep], coords[keep]
            pred = point_sample_views(mask_logits.float(), views, coords)
            gt = point_sample_views(targets.masks.to(device), views, coords)
            cost = (
                cost + self.bce_weight * pairwise_bce(pred, gt) + self.dice_weight * pairwise_dice(pred, gt)
            )
        return cost

    @torch.no_grad()
    def __call__(
        self,
        class_logits: torch.Tensor,
        mask_logits: torch.Tensor,
        targets: list[Targets],
        layer: str = "final",
        generator: torch.Generator | None = None,
    ) -> list[MatchIndices]:
        """Match every sequence of a batch.

        class_logits: (B, K, C+1) (last column = no-object), or (B, S, K, C+1) for S phases matched
                      jointly; mask_logits: (B, K, N, h, w); targets: B `Targets`.
        layer: name of the decoder layer, used in error messages.
        Returns per sequence (query indices, target indices), int64 on the logits' device.
        """
        check_finite("class logits", class_logits, layer)
        check_finite("mask logits", mask_logits, layer)
        if len(targets) != mask_logits.shape[0]:
            raise ValueError(f"{len(targets)} target sets for a batch of {mask_logits.shape[0]}")
        device = mask_logits.device
        indices = []
        for b, target in enumerate(targets):
            cost = self.cost_matrix(class_logits[b], mask_logits[b], target, generator)
            # finite logits can still overflow into an inf cost; scipy must never see it
            check_finite("matching cost", cost, layer)
            rows, cols = solve_assignment(cost)
            indices.append((rows.to(device), cols.to(device)))
        return indices
