"""Set-prediction loss of the mask decoder (Mask2Former's criterion over sequence-level masks).

For every decoder layer (each matched separately, deep supervision):

* loss_ce:   cross-entropy of all K queries, matched ones to their target class, the others to
             no-object; the no-object class is weighted by `eos_coef` (weighted mean over queries);
* loss_bce:  BCE-with-logits of each matched mask on importance-sampled points over all its views,
             averaged over the mask's valid points;
* loss_dice: dice loss of each matched mask over the same points;

the mask terms are summed over masks and divided by the number of matched masks (all-reduced over
processes). Pixels outside `Targets.valid` never contribute. The final layer's terms carry no
suffix, earlier layers' terms end in `_<layer index>`; `loss_sem` is the weighted sum over layers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F

from pano3d.losses.config import SetCriterionConfig
from pano3d.losses.matcher import HungarianMatcher, MatchIndices, check_finite
from pano3d.losses.point_sampling import point_sample_views, sample_uncertain_points, valid_point_weights
from pano3d.losses.targets import Targets

LayerPrediction = tuple[torch.Tensor, torch.Tensor]  # (class_logits, mask_logits) of one decoder layer


@dataclass
class SetCriterionOutput:
    """losses: named scalar terms (per layer and `loss_sem`, the weighted total).
    indices: final-layer matching, per sequence (query indices, target indices)."""

    losses: dict[str, torch.Tensor]
    indices: list[MatchIndices]

    @property
    def total(self) -> torch.Tensor:
        return self.losses["loss_sem"]


def count_matched_masks(
    targets: Sequence[Targets], num_queries: int, device: torch.device, across_ranks: bool = True
) -> torch.Tensor:
    """Number of matched masks over the batch, averaged over processes (an all-reduce, unless
    `across_ranks` is False: evaluation counts its own), at least 1."""
    count = torch.tensor(
        float(sum(min(t.num_targets, num_queries) for t in targets)), device=device, dtype=torch.float32
    )
    if across_ranks and dist.is_available() and dist.is_initialized():
        dist.all_reduce(count)
        count = count / dist.get_world_size()
    return count.clamp(min=1.0)


class SetCriterion:
    """Mask2Former-style set criterion; call it with every layer's prediction, final layer last."""

    def __init__(self, num_classes: int, config: SetCriterionConfig | None = None) -> None:
        self.config = config or SetCriterionConfig()
        self.config.validate()
        self.num_classes = num_classes
        c = self.config
        self.matcher = HungarianMatcher(c.class_weight, c.bce_weight, c.dice_weight, c.match_num_points)

    def class_weights(self, device: torch.device) -> torch.Tensor:
        weights = torch.ones(self.num_classes + 1, device=device)
        weights[-1] = self.config.eos_coef
        return weights

    def class_loss(
        self, class_logits: torch.Tensor, targets: Sequence[Targets], indices: list[MatchIndices]
    ) -> torch.Tensor:
        """class_logits (B, K, C+1) or (B, S, K, C+1) (mean over the S phases)."""
        logits = class_logits.float()
        if logits.dim() == 3:
            logits = logits[:, None]
        batch, phases, num_queries, _ = logits.shape
        target_classes = torch.full(
            (batch, num_queries), self.num_classes, dtype=torch.int64, device=logits.device
        )
        for b, (rows, cols) in enumerate(indices):
            target_classes[b, rows] = targets[b].labels.to(logits.device)[cols]
        target_classes = target_classes[:, None].expand(-1, phases, -1)
        return F.cross_entropy(
            logits.reshape(-1, logits.shape[-1]),
            target_classes.reshape(-1),
            self.class_weights(logits.device),
        )

    def mask_losses(
        self,
        mask_logits: torch.Tensor,
        targets: Sequence[Targets],
        indices: list[MatchIndices],
        num_masks: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sum over matched masks of (BCE, dice), each divided by `num_masks`. mask_logits (B,K,N,h,w)."""
        c = self.config
        bce_total = mask_logits.new_zeros((), dtype=torch.float32)
        dice_total = mask_logits.new_zeros((), dtype=torch.float32)
        for b, (rows, cols) in enumerate(indices):
            if rows.numel() == 0:
                continue
            device = mask_logits.device
            pred_masks = mask_logits[b, rows].float()  # (L, N, h, w)
            gt_masks = targets[b].masks.to(device)[cols]  # (L, N, H, W)
            valid = targets[b].valid.to(device)
            views, coords = sample_uncertain_points(
                pred_masks, valid, c.num_points, c.oversample_ratio, c.importance_sample_ratio, generator
            )
            weights = valid_point_weights(valid, views, coords)
            pred = point_sample_views(pred_masks, views, coords)
            gt = point_sample_views(gt_masks, views, coords)
            bce = F.binary_cross_entropy_with_logits(pred, gt, reduction="none")
            bce_total = bce_total + ((bce * weights).sum(1) / weights.sum(1).clamp(min=1)).sum()
            probs = pred.sigmoid() * weights
            gt = gt * weights
            dice = 1 - (2 * (probs * gt).sum(1) + 1) / (probs.sum(1) + gt.sum(1) + 1)
            dice_total = dice_total + dice.sum()
        return bce_total / num_masks, dice_total / num_masks

    def __call__(
        self,
        layer_predictions: Sequence[LayerPrediction],
        targets: Sequence[Targets],
        generator: torch.Generator | None = None,
        across_ranks: bool = True,
    ) -> SetCriterionOutput:
        """layer_predictions: per decoder layer (class_logits (B, K, C+1) [or (B, S, K, C+1) for S
        phases supervised jointly], mask_logits (B, K, N, h, w)), final layer last.
        targets: one `Targets` per sequence (masks at any resolution, e.g. the image's).
        across_ranks: normalise by the mask count of all processes (training under DDP); False
        for a rank-local loss (evaluation)."""
        if len(layer_predictions) == 0:
            raise ValueError("the set criterion needs at least one decoder layer's prediction")
        num_layers = len(layer_predictions)
        layers = range(num_layers) if self.config.deep_supervision else [num_layers - 1]
        final_masks = layer_predictions[-1][1]
        num_masks = count_matched_masks(targets, final_masks.shape[1], final_masks.device, across_ranks)
        c = self.config
        losses: dict[str, torch.Tensor] = {}
        total = final_masks.new_zeros((), dtype=torch.float32)
        final_indices: list[MatchIndices] = []
        for layer in layers:
            is_final = layer == num_layers - 1
            name = f"{layer} (final)" if is_final else str(layer)
            class_logits, mask_logits = layer_predictions[layer]
            with torch.autocast(device_type=mask_logits.device.type, enabled=False):
                indices = self.matcher(class_logits, mask_logits, list(targets), name, generator)
                loss_ce = self.class_loss(class_logits, targets, indices)
                loss_bce, loss_dice = self.mask_losses(mask_logits, targets, indices, num_masks, generator)
            for term, value in (("ce", loss_ce), ("bce", loss_bce), ("dice", loss_dice)):
                check_finite(f"loss_{term}", value.detach(), name)
            suffix = "" if is_final else f"_{layer}"
            losses[f"loss_ce{suffix}"] = loss_ce
            losses[f"loss_bce{suffix}"] = loss_bce
            losses[f"loss_dice{suffix}"] = loss_dice
            total = total + c.class_weight * loss_ce + c.bce_weight * loss_bce + c.dice_weight * loss_dice
            if is_final:
                final_indices = indices
        losses["loss_sem"] = total
        return SetCriterionOutput(losses=losses, indices=final_indices)
