"""Raw model outputs -> per-pixel semantic / instance labels, segments and a `Prediction` (torch).

Inputs (one sequence): class_logits (K, C + 1) (last column = no object), mask_logits (K, N, h, w)
at mask resolution. Mask logits are bilinearly resized to the frame size H x W (PyTorch's
`align_corners=False` rule), then passed through a sigmoid, so every pixel (hence every 3D point)
gets labels.

Memory: nothing of size (K, N, H, W) is built. Work goes tile by tile (one frame, a band of rows,
all queries) through `iter_mask_probability_tiles`, with at most `tile_elements` floats per tile.

* Semantic (Mask2Former's semantic inference, marginalised over queries):
  P(c | x) = sum_k softmax(class_logits_k)[c] * sigmoid(m_k(x)) over real classes c;
  semantic = argmax_c, or -1 where max_c P(c | x) <= `semantic_min_probability`.
* Instances / panoptic (Mask2Former's panoptic inference over the whole sequence):
  1. class_score_k, label_k = max / argmax over real classes of softmax(class_logits_k); keep k
     if the argmax over all C + 1 columns is not "no object" and class_score_k > object_threshold.
  2. mask_k = {x : sigmoid(m_k(x)) >= mask_threshold} over all frames;
     score_k = class_score_k * mean of sigmoid(m_k) inside mask_k; drop k when mask_k is empty.
  3. Winner takes all: each pixel goes to argmax_k score_k * sigmoid(m_k(x)) if that query's
     probability there is >= mask_threshold, else to nothing.
  4. Overlap filter: drop k if it wins less than `overlap_threshold` of mask_k. With
     `iterations` > 1, steps 3-4 are redone on the survivors.
  5. One segment per surviving thing query; the surviving queries of one stuff class merge into
     one segment. Segment ids are 1..S by decreasing score and are shared by all frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from pano3d.errors import NonFiniteError, UserError
from pano3d.inference.cleanup import clean_sequence
from pano3d.prediction import DEFAULT_MIN_CONFIDENCE, Prediction, Segment, kept_points, resolve_min_confidence
from pano3d.prediction.masks import iter_mask_probability_tiles, resize_logits_rows
from pano3d.prediction.segments import segment_geometry


@dataclass
class PostprocessConfig:
    """Thresholds of the panoptic inference (module doc) and of the exported point cloud."""

    object_threshold: float = 0.5
    mask_threshold: float = 0.5
    overlap_threshold: float = 0.8
    iterations: int = 1
    semantic_min_probability: float = 0.0
    min_confidence: float | None = None  # None: the model's recommendation, else DEFAULT_MIN_CONFIDENCE
    tile_elements: int = 1 << 23
    device: str = "cpu"  # where the tiles are computed (e.g. "cuda"); results always come back as numpy

    def __post_init__(self) -> None:  # checked when built (CLI flags), before any model runs
        flags = {
            "object_threshold": "--object-threshold",
            "mask_threshold": "--mask-threshold",
            "overlap_threshold": "overlap_threshold",
            "semantic_min_probability": "semantic_min_probability",
        }
        for name, flag in flags.items():
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise UserError(f"{flag} must be a probability in [0, 1], got {value}")
        if self.min_confidence is not None and not (
            math.isfinite(self.min_confidence) and self.min_confidence >= 0
        ):
            raise UserError(
                f"--min-confidence must be a finite number >= 0 (confidence is >= 1; default "
                f"{DEFAULT_MIN_CONFIDENCE}), got {self.min_confidence}"
            )
        if self.iterations < 1 or self.tile_elements < 1:
            raise UserError("postprocess: iterations and tile_elements must be >= 1")


@dataclass
class ModelOutputs:
    """What the model returns for one sequence of N frames (torch or numpy, any float dtype).

    points (N, H, W, 3); conf (N, H, W); camera_poses (N, 4, 4) camera-to-world OpenCV;
    intrinsics (N, 3, 3); class_logits (K, C + 1); mask_logits (K, N, h, w);
    query_embeddings (K, D) in the text space; logit_scale: the class-logit multiplier;
    depth (N, H, W): z of the per-view (own-camera) pointmaps, None when the model gives none.
    """

    points: torch.Tensor
    conf: torch.Tensor
    camera_poses: torch.Tensor
    intrinsics: torch.Tensor
    class_logits: torch.Tensor
    mask_logits: torch.Tensor
    query_embeddings: torch.Tensor | None = None
    logit_scale: float | None = None
    depth: torch.Tensor | None = None


@dataclass
class SegmentationResult:
    """semantic (N, H, W) int32 (-1 none); semantic_probability (N, H, W) float32;
    instance (N, H, W) int32 (0 none); query_scores (K,) float32: score_k = class score x mean mask
    probability inside the mask, for every query (kept or not; 0 for an empty mask)."""

    semantic: np.ndarray
    semantic_probability: np.ndarray
    instance: np.ndarray
    segments: list[Segment]
    query_scores: np.ndarray


def semantic_probabilities(
    class_logits: torch.Tensor, mask_logits: torch.Tensor, frame: int, size: tuple[int, int]
) -> torch.Tensor:
    """(C, H, W) marginal class probabilities of one frame (for evaluation code that needs them)."""
    class_probs = class_logits.float().softmax(-1)[:, :-1]
    probs = resize_logits_rows(mask_logits[:, frame], size, slice(0, size[0])).sigmoid_()
    return torch.einsum("kc,kyx->cyx", class_probs, probs)


def _assign_pixels(
    mask_logits: torch.Tensor,
    size: tuple[int, int],
    queries: torch.Tensor,
    scores: torch.Tensor,
    mask_threshold: float,
    tile_elements: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Winner-takes-all over `queries` -> (N, H, W) int32 query index (-1 none), won areas (len(queries),)."""
    num_frames = mask_logits.shape[1]
    winners = np.full((num_frames, *size), -1, np.int32)
    won = torch.zeros(len(queries), dtype=torch.int64, device=mask_logits.device)
    if len(queries) == 0:
        return winners, won.cpu().numpy()
    queries = queries.to(mask_logits.device)
    scores = scores.to(mask_logits.device)
    subset = mask_logits[queries]
    for frame, rows, probs in iter_mask_probability_tiles(subset, size, tile_elements):
        _, best = (scores[:, None, None] * probs).max(dim=0)
        best_prob = probs.gather(0, best[None])[0]
        assigned = best_prob >= mask_threshold
        won += torch.bincount(best[assigned], minlength=len(queries))
        winners[frame, rows] = torch.where(assigned, queries[best], -1).cpu().numpy()
    return winners, won.cpu().numpy()


def segment_queries(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    size: tuple[int, int],
    class_names: list[str],
    is_thing: np.ndarray,
    config: PostprocessConfig | None = None,
) -> SegmentationResult:
    """Semantic and panoptic inference for a sequence (module doc). size = (H, W) of the frames."""
    config = config or PostprocessConfig()
    num_queries, num_frames = mask_logits.shape[:2]
    num_classes = class_logits.shape[1] - 1
    if len(class_names) != num_classes:
        raise ValueError(f"{len(class_names)} class names for {num_classes} classes in class_logits")
    device = torch.device(config.device)
    mask_logits = mask_logits.to(device)
    all_probs = class_logits.to(device).float().softmax(-1)
    class_probs = all_probs[:, :-1]
    class_score, label = class_probs.max(-1)
    candidate = (all_probs.argmax(-1) != num_classes) & (class_score > config.object_threshold)

    semantic = np.empty((num_frames, *size), np.int32)
    semantic_probability = np.empty((num_frames, *size), np.float32)
    mask_area = torch.zeros(num_queries, dtype=torch.float64, device=device)
    mask_prob_sum = torch.zeros(num_queries, dtype=torch.float64, device=device)
    tiles = iter_mask_probability_tiles(mask_logits, size, config.tile_elements, channels=num_classes)
    for frame, rows, probs in tiles:
        marginal = torch.einsum("kc,kyx->cyx", class_probs, probs)
        best_prob, best_class = marginal.max(dim=0)
        best_class[best_prob <= config.semantic_min_probability] = -1
        semantic[frame, rows] = best_class.cpu().numpy()
        semantic_probability[frame, rows] = best_prob.cpu().numpy()
        inside = probs >= config.mask_threshold
        mask_area += inside.sum(dim=(1, 2))
        mask_prob_sum += (probs * inside).sum(dim=(1, 2))

    mask_score = (mask_prob_sum / mask_area.clamp(min=1)).float()
    scores = (class_score * mask_score).cpu()
    mask_area = mask_area.cpu()
    kept = torch.nonzero(candidate.cpu() & (mask_area > 0)).flatten()
    winners = np.full((num_frames, *size), -1, np.int32)
    for _ in range(max(1, config.iterations)):
        winners, won = _assign_pixels(
            mask_logits, size, kept, scores[kept], config.mask_threshold, config.tile_elements
        )
        survives = torch.from_numpy(won > 0) & (
            torch.from_numpy(won).double() >= config.overlap_threshold * mask_area[kept]
        )
        if bool(survives.all()):
            break
        dropped = kept[~survives].numpy()
        winners[np.isin(winners, dropped)] = -1
        kept = kept[survives]

    query_scores = scores.numpy()
    segments, query_to_segment = _build_segments(
        kept.numpy(), query_scores, label.cpu().numpy(), class_names, is_thing
    )
    lookup = np.zeros(num_queries + 1, np.int32)
    for query, segment_id in query_to_segment.items():
        lookup[query] = segment_id
    instance = lookup[winners]  # index -1 -> lookup[-1] == 0 (the extra slot)
    pixel_counts = np.bincount(instance.ravel(), minlength=len(segments) + 1)
    segments = [replace(s, pixel_count=int(pixel_counts[s.id])) for s in segments]
    return SegmentationResult(
        semantic, semantic_probability, instance, segments, query_scores.astype(np.float32)
    )


def _build_segments(
    kept: np.ndarray, scores: np.ndarray, labels: np.ndarray, class_names: list[str], is_thing: np.ndarray
) -> tuple[list[Segment], dict[int, int]]:
    """Group kept queries into segments (stuff merged per class); ids 1..S by decreasing score."""
    groups: dict[tuple[str, int], list[int]] = {}
    for query in kept.tolist():
        cls = int(labels[query])
        key = ("thing", query) if is_thing[cls] else ("stuff", cls)
        groups.setdefault(key, []).append(query)
    ordered = sorted(groups.values(), key=lambda qs: (-max(scores[q] for q in qs), qs[0]))
    segments, query_to_segment = [], {}
    for segment_id, queries in enumerate(ordered, start=1):
        cls = int(labels[queries[0]])
        segments.append(
            Segment(
                id=segment_id,
                class_id=cls,
                class_name=class_names[cls],
                is_thing=bool(is_thing[cls]),
                score=float(max(scores[q] for q in queries)),
                query_indices=sorted(queries),
            )
        )
        query_to_segment.update({q: segment_id for q in queries})
    return segments, query_to_segment


def _numpy(value, dtype) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = (
            value.detach().cpu().float().numpy()
            if value.is_floating_point()
            else value.detach().cpu().numpy()
        )
    return np.ascontiguousarray(np.asarray(value), dtype=dtype)


def build_prediction(
    outputs: ModelOutputs,
    images: np.ndarray,
    frame_names: list[str],
    class_names: list[str],
    is_thing: np.ndarray,
    config: PostprocessConfig | None = None,
    notes: list[str] | None = None,
) -> Prediction:
    """Turn one sequence's model outputs and its (N, H, W, 3) uint8 input frames into a `Prediction`."""
    config = config or PostprocessConfig()
    is_thing = np.asarray(is_thing, bool)
    height, width = images.shape[1:3]
    class_logits = torch.as_tensor(outputs.class_logits).detach().cpu().float()
    mask_logits = torch.as_tensor(outputs.mask_logits).detach().cpu()
    notes = list(notes or [])
    for name, tensor in (("class logits", class_logits), ("mask logits", mask_logits)):
        if not bool(torch.isfinite(tensor).all()):
            raise NonFiniteError(
                f"the model produced {int((~torch.isfinite(tensor)).sum())} non-finite value(s) (NaN/inf) in "
                f"its {name}; the checkpoint is corrupt or its training diverged: use another model"
            )
    result = segment_queries(class_logits, mask_logits, (height, width), class_names, is_thing, config)
    clean = clean_sequence(
        _numpy(outputs.points, np.float32),
        _numpy(outputs.conf, np.float32),
        None if outputs.depth is None else _numpy(outputs.depth, np.float32),
        notes,
    )
    points, confidence, depth = clean.points, clean.confidence, clean.depth
    if config.min_confidence is None:  # called directly, not through `Predictor` (which resolved it)
        config = replace(config, min_confidence=resolve_min_confidence(None))
    valid = kept_points(points, confidence, config.min_confidence)
    segments = segment_geometry(result.segments, result.instance[valid], points[valid])
    has_queries = outputs.query_embeddings is not None and outputs.logit_scale is not None
    return Prediction(
        images=np.ascontiguousarray(images, np.uint8),
        points=points,
        confidence=confidence,
        camera_poses=_numpy(outputs.camera_poses, np.float32),
        intrinsics=_numpy(outputs.intrinsics, np.float32),
        semantic=result.semantic,
        instance=result.instance,
        segments=segments,
        class_names=list(class_names),
        is_thing=is_thing,
        frame_names=list(frame_names),
        query_embeddings=_numpy(outputs.query_embeddings, np.float32) if has_queries else None,
        query_mask_logits=_numpy(mask_logits, np.float16),
        query_scores=result.query_scores,
        query_class_logits=class_logits.numpy(),
        logit_scale=float(outputs.logit_scale) if has_queries else None,
        notes=notes,
        min_confidence=config.min_confidence,
        depth=depth,
    )
