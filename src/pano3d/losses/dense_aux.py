"""Dense auxiliary losses on the per-pixel read-outs of the mask features (`heads.dense_aux`).

Not in the paper. They give a small from-scratch model mask features that already separate
classes and instances before (and while) the Hungarian set loss trains the queries:

- `dense_class_loss`: cross-entropy of the per-pixel class logits, bilinearly upsampled to the
  label resolution, against the semantic labels (-1 ignored);
- `scale_invariant_depth_loss` (Eigen et al., 2014, lambda = 0.85): of the per-pixel log depth,
  upsampled to the depth map, per image;
- `discriminative_loss` (De Brabandere et al., 2017): per image, pull the embeddings of a panoptic
  segment (a thing instance, or all pixels of one stuff class) to within `delta_var` of their mean,
  push the means of different segments at least `2 * delta_dist` apart, and keep means small.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from pano3d.errors import UserError

# panoptic id of stuff pixels: a value no instance id reaches, plus the class index
_STUFF_ID_OFFSET = 1 << 40


@dataclass
class DenseAuxLossConfig:
    """Weights of the dense auxiliary losses (0 disables one) and the discriminative margins."""

    class_weight: float = 1.0
    embed_weight: float = 1.0
    depth_weight: float = 0.0
    depth_lambda: float = 0.85
    delta_var: float = 0.5
    delta_dist: float = 1.5
    regularization: float = 0.001

    def validate(self) -> None:
        keys = ("class_weight", "embed_weight", "depth_weight", "depth_lambda", "delta_var", "delta_dist")
        for key in (*keys, "regularization"):
            if getattr(self, key) < 0:
                raise UserError(f"config key 'dense_aux.{key}' must be >= 0, got {getattr(self, key)}")


def dense_class_loss(class_logits: torch.Tensor, semantic: torch.Tensor) -> torch.Tensor:
    """class_logits (B, N, h4, w4, C), semantic (B, N, H, W) int64 (-1 = ignore) -> scalar CE."""
    B, N, h4, w4, C = class_logits.shape
    logits = class_logits.float().reshape(B * N, h4, w4, C).permute(0, 3, 1, 2)
    H, W = semantic.shape[-2:]
    if (h4, w4) != (H, W):
        logits = F.interpolate(logits, size=(H, W), mode="bilinear", align_corners=False)
    target = semantic.reshape(B * N, H, W)
    if not bool((target >= 0).any()):
        return logits.sum() * 0
    return F.cross_entropy(logits, target, ignore_index=-1)


def scale_invariant_depth_loss(
    log_depth: torch.Tensor, depth: torch.Tensor, lam: float = 0.85
) -> torch.Tensor:
    """log_depth (B, N, h4, w4), depth (B, N, H, W) metres (0 / non-finite = invalid) -> scalar.

    Per image: sqrt(mean(g^2) - lam * mean(g)^2) with g = log_depth - log(depth) over valid pixels
    (lam = 1 is fully scale-invariant), averaged over images with a valid pixel.
    """
    B, N, h4, w4 = log_depth.shape
    H, W = depth.shape[-2:]
    pred = log_depth.float().reshape(B * N, 1, h4, w4)
    if (h4, w4) != (H, W):
        pred = F.interpolate(pred, size=(H, W), mode="bilinear", align_corners=False)
    pred = pred.reshape(B * N, H * W)
    gt = depth.float().reshape(B * N, H * W)
    valid = torch.isfinite(gt) & (gt > 0)
    count = valid.sum(dim=1)
    keep = count > 0
    if not bool(keep.any()):
        return pred.sum() * 0
    diff = torch.where(valid, pred - torch.log(torch.where(valid, gt, torch.ones_like(gt))), 0.0)
    mean = diff.sum(dim=1)[keep] / count[keep]
    mean_sq = (diff**2).sum(dim=1)[keep] / count[keep]
    return torch.sqrt((mean_sq - lam * mean**2).clamp(min=1e-8)).mean()


def nearest_labels(labels: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(..., H, W) integer map -> (..., h, w): the label at the centre of each output cell."""
    H, W = labels.shape[-2:]
    h, w = size
    rows = ((torch.arange(h, device=labels.device) + 0.5) * H / h).long().clamp_(0, H - 1)
    cols = ((torch.arange(w, device=labels.device) + 0.5) * W / w).long().clamp_(0, W - 1)
    return labels[..., rows, :][..., cols]


def panoptic_ids(semantic: torch.Tensor, instance: torch.Tensor) -> torch.Tensor:
    """Per pixel: the instance id for things, offset + class for stuff, -1 where unlabelled."""
    stuff = _STUFF_ID_OFFSET + semantic
    ids = torch.where(instance > 0, instance, stuff)
    return torch.where(semantic >= 0, ids, torch.full_like(ids, -1))


def discriminative_loss(
    embeddings: torch.Tensor,
    semantic: torch.Tensor,
    instance: torch.Tensor,
    config: DenseAuxLossConfig | None = None,
) -> torch.Tensor:
    """embeddings (B, N, h4, w4, E); semantic / instance (B, N, H, W) -> scalar loss.

    Labels are sampled at the embedding grid (nearest). Each image is its own problem: segments of
    different frames are not compared (the queries, not this loss, carry identity across frames).
    """
    config = config or DenseAuxLossConfig()
    B, N, h4, w4, E = embeddings.shape
    ids = panoptic_ids(nearest_labels(semantic, (h4, w4)), nearest_labels(instance, (h4, w4)))
    flat = embeddings.float().reshape(B * N, h4 * w4, E)
    ids = ids.reshape(B * N, h4 * w4)
    terms = []
    for image in range(B * N):
        valid = ids[image] >= 0
        if not bool(valid.any()):
            continue
        _, segment = torch.unique(ids[image][valid], return_inverse=True)
        pixels = flat[image][valid]
        count = int(segment.max()) + 1
        sizes = torch.bincount(segment, minlength=count).clamp_(min=1).to(pixels.dtype)
        means = torch.zeros(count, E, dtype=pixels.dtype, device=pixels.device).index_add_(0, segment, pixels)
        means = means / sizes[:, None]
        pull = F.relu((pixels - means[segment]).norm(dim=-1) - config.delta_var) ** 2
        variance = (torch.zeros(count, dtype=pixels.dtype, device=pixels.device).index_add_(0, segment, pull)
                    / sizes).mean()  # fmt: skip
        distance = pixels.new_zeros(())
        if count > 1:
            gaps = torch.cdist(means, means)
            off_diagonal = ~torch.eye(count, dtype=torch.bool, device=pixels.device)
            distance = (F.relu(2 * config.delta_dist - gaps[off_diagonal]) ** 2).mean()
        terms.append(variance + distance + config.regularization * means.norm(dim=-1).mean())
    if not terms:
        return embeddings.sum() * 0
    return torch.stack(terms).mean()


def dense_aux_losses(
    outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    batch: dict,
    config: DenseAuxLossConfig | None = None,
) -> dict[str, torch.Tensor]:
    """outputs: (class logits, embeddings, log depth) of `DenseAuxHead`; batch: `semantic`,
    `instance`, `depth` (B, N, H, W). -> the weighted terms with a non-zero weight."""
    config = config or DenseAuxLossConfig()
    class_logits, embeddings, log_depth = outputs
    out = {}
    if config.class_weight:
        out["dense_class"] = config.class_weight * dense_class_loss(class_logits, batch["semantic"])
    if config.embed_weight:
        out["dense_embed"] = config.embed_weight * discriminative_loss(
            embeddings, batch["semantic"], batch["instance"], config
        )
    if config.depth_weight:
        out["dense_depth"] = config.depth_weight * scale_invariant_depth_loss(
            log_depth, batch["depth"], config.depth_lambda
        )
    return out
