"""Sequence-level panoptic targets built from per-pixel semantic / instance label maps.

Every target is one segment's mask over *all* frames of a sequence, so that one query is matched to
one 3D instance in every view (ODIN / PanSt3R style):

* each thing instance (instance id > 0 whose majority semantic class is a thing class) is one target
  with that majority class;
* each stuff class present is one target covering its pixels (outside the thing targets);
* pixels with semantic -1 (ignore), and thing-class pixels that carry no instance id (their
  instance is unknown), are excluded through the per-pixel `valid` mask, as are all pixels of
  views masked out by `view_valid`;
* a target without any valid pixel is dropped (no query could see it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from pano3d.errors import UserError


@dataclass
class Targets:
    """Panoptic targets of one sequence.

    labels: (M,) int64 class ids in [0, C).
    masks:  (M, N, H, W) bool, one mask per segment over all N views (always inside `valid`).
    valid:  (N, H, W) bool, pixels that may contribute to the mask losses.
    """

    labels: torch.Tensor
    masks: torch.Tensor
    valid: torch.Tensor

    @property
    def num_targets(self) -> int:
        return int(self.labels.shape[0])

    def to(self, device: torch.device | str) -> Targets:
        return Targets(self.labels.to(device), self.masks.to(device), self.valid.to(device))


def restrict_targets(targets: Targets, valid: torch.Tensor) -> Targets:
    """Intersect the targets with a (N, H, W) bool mask and drop targets left without pixels."""
    valid = targets.valid & valid
    masks = targets.masks & valid
    keep = masks.flatten(1).any(dim=1)
    return Targets(targets.labels[keep], masks[keep], valid)


def build_targets(
    semantic: torch.Tensor,
    instance: torch.Tensor,
    thing_classes: Sequence[bool],
    view_valid: torch.Tensor | None = None,
) -> Targets:
    """Panoptic targets of one sequence.

    semantic:      (N, H, W) int64 class ids in [0, C), -1 = ignore.
    instance:      (N, H, W) int64 scene-level instance ids (consistent across views), 0 = none.
    thing_classes: C booleans, True for thing classes.
    view_valid:    optional (N,) bool, False for views that must not contribute (masked frames).
    Targets are ordered things first (by instance id), then stuff (by class id).
    """
    if semantic.shape != instance.shape or semantic.dim() != 3:
        raise UserError(
            f"semantic {tuple(semantic.shape)} and instance {tuple(instance.shape)} must both be (N, H, W)"
        )
    num_classes = len(thing_classes)
    if semantic.numel() and (semantic.max() >= num_classes or semantic.min() < -1):
        raise UserError(
            f"semantic labels must be in [-1, {num_classes - 1}] for {num_classes} classes, got "
            f"[{int(semantic.min())}, {int(semantic.max())}]"
        )
    device = semantic.device
    is_thing = torch.as_tensor(list(thing_classes), dtype=torch.bool, device=device)
    labelled = semantic >= 0

    thing_labels, thing_masks = _thing_targets(semantic, instance, is_thing, labelled)
    covered = thing_masks.any(dim=0) if thing_masks.shape[0] else torch.zeros_like(labelled)

    stuff_classes = torch.unique(semantic[labelled & ~covered])
    stuff_classes = stuff_classes[~is_thing[stuff_classes]]
    stuff_masks = (semantic[None] == stuff_classes[:, None, None, None]) & ~covered

    # thing pixels outside any thing target have no known instance: ignore them
    unknown_thing = labelled & is_thing[semantic.clamp(min=0)] & ~covered
    valid = labelled & ~unknown_thing
    if view_valid is not None:
        valid = valid & view_valid.to(device=device, dtype=torch.bool)[:, None, None]
    targets = Targets(
        labels=torch.cat([thing_labels, stuff_classes]).to(torch.int64),
        masks=torch.cat([thing_masks, stuff_masks]),
        valid=valid,
    )
    return restrict_targets(targets, valid)


def _thing_targets(
    semantic: torch.Tensor, instance: torch.Tensor, is_thing: torch.Tensor, labelled: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Instance ids with a thing majority class -> (labels (M,), masks (M, N, H, W))."""
    has_instance = labelled & (instance > 0)
    ids, inverse = torch.unique(instance[has_instance], return_inverse=True)
    num_classes = is_thing.shape[0]
    votes = torch.zeros(ids.shape[0] * num_classes, dtype=torch.int64, device=semantic.device)
    votes.index_add_(0, inverse * num_classes + semantic[has_instance], torch.ones_like(inverse))
    majority = votes.view(ids.shape[0], num_classes).argmax(dim=1)  # ties -> smallest class id
    keep = is_thing[majority]
    ids, majority = ids[keep], majority[keep]
    masks = (instance[None] == ids[:, None, None, None]) & labelled
    return majority, masks


def build_batch_targets(batch: dict, view_valid: torch.Tensor | None = None) -> list[Targets]:
    """Targets of every sequence of a collated batch.

    batch: `semantic` (B, N, H, W), `instance` (B, N, H, W), `thing_classes`: list[bool] or a (C,)
    bool tensor shared by all samples, or one such list per sample / a (B, C) tensor.
    view_valid: optional (B, N) bool.
    """
    for key in ("semantic", "instance", "thing_classes"):
        if key not in batch:
            raise UserError(f"the batch has no '{key}' entry, which the segmentation loss needs")
    thing_classes = batch["thing_classes"]
    if isinstance(thing_classes, torch.Tensor):
        per_sample = thing_classes.dim() == 2
        thing_classes = thing_classes.tolist()
    else:
        per_sample = len(thing_classes) > 0 and isinstance(thing_classes[0], (list, tuple))
    return [
        build_targets(
            batch["semantic"][b],
            batch["instance"][b],
            thing_classes[b] if per_sample else thing_classes,
            None if view_valid is None else view_valid[b],
        )
        for b in range(batch["semantic"].shape[0])
    ]
