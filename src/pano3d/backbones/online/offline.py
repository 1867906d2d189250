"""The official offline sequence (MUSt3R `must3r_inference` 'linseq' + `inference_multi_ar`).

1. Keyframes: `linspace(0, n-1, num_mem_images)`; views are reordered keyframes first.
2. Memory updates over the keyframes in `mem_batches` (`[init_num_images, batch_num_views, ...]`),
   each batch one decoder call; views of a batch are grouped by image size in sorted (H, W)
   order, so the reference view is the first view of the first size group of the first batch.
3. Optional refinement: the update batches are replayed `num_refinements` times against the full
   memory; each replayed view's memory tokens are overwritten in place (the reference view's never).
4. Render: every view (or, with `render_once`, only the non-keyframes) is predicted from the
   final memory, one call per size group.
Steps 2-4 are the shared online loop (`loop.run_online_loop`) with these batches, refinements and
render chunks; the decoder calls are the bare backbone's.

Difference from the official code: in a refinement pass a view's new tokens are matched to its
old tokens by view identity. The official code matches them by position in the batch, which
pairs the wrong views when a batch mixes image sizes listed out of sorted order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pano3d.backbones.online.decoder import DecoderGroup
from pano3d.backbones.online.keyframes import linspace_keyframes
from pano3d.backbones.online.loop import run_online_loop
from pano3d.backbones.online.memory import Memory
from pano3d.backbones.online.model import OnlineBackbone
from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.geometry.cameras import camera_poses_from_pointmaps, estimate_focal


def official_keyframes(num_images: int, num_mem_images: int) -> list[int]:
    """Official 'linseq' keyframes: np.linspace(0, n-1, k, dtype=int) (k clamped to [1, n])."""
    return linspace_keyframes(num_images, num_mem_images, rounding="floor")


def memory_batches(num_keyframes: int, init_num_images: int = 2, batch_num_views: int = 1) -> list[int]:
    """Official update batch sizes: [min(init, k), then batch_num_views until k views are in]."""
    if init_num_images < 1 or batch_num_views < 1:
        raise ValueError("init_num_images and batch_num_views must be >= 1")
    batches = [min(init_num_images, num_keyframes)]
    while sum(batches) < num_keyframes:
        batches.append(min(batch_num_views, num_keyframes - sum(batches)))
    return batches


def group_by_size(sizes: Sequence[tuple[int, int]], max_batch: int | None = None) -> list[list[int]]:
    """Indices grouped by image size, groups in sorted (H, W) order, input order inside a group,
    each group split into chunks of at most `max_batch` (official `stack_views`)."""
    groups: dict[tuple[int, int], list[int]] = {}
    for i, size in enumerate(sizes):
        groups.setdefault(tuple(size), []).append(i)
    out = []
    for size in sorted(groups):
        idx = groups[size]
        step = max_batch or len(idx)
        out.extend(idx[i : i + step] for i in range(0, len(idx), step))
    return out


@dataclass
class ViewPrediction:
    """One view: points / local_points (H, W, 3), conf (H, W), focal () and camera_pose (4, 4)
    camera-to-world (the reference camera's frame), raw (H, W, 7)."""

    points: torch.Tensor
    local_points: torch.Tensor
    conf: torch.Tensor
    focal: torch.Tensor
    camera_pose: torch.Tensor
    raw: torch.Tensor


@dataclass
class OfflineResult:
    """memory_pass: predictions of the keyframes from their update pass, keyed by input index.
    views: final predictions keyed by input index (all views, or the non-keyframes plus the
    memory-pass keyframes with `render_once`). order: keyframes then the other views."""

    views: dict[int, ViewPrediction]
    memory_pass: dict[int, ViewPrediction]
    keyframes: list[int]
    order: list[int]
    memory: Memory


def _predict(raw: torch.Tensor, activation: str) -> list[ViewPrediction]:
    """raw (n, H, W, 7) -> per-view predictions with focal and pose (official postprocess)."""
    pred = postprocess_raw(raw, activation)
    focal = estimate_focal(pred["local_points"])
    poses = camera_poses_from_pointmaps(pred["local_points"], pred["points"], pred["conf"])
    return [
        ViewPrediction(
            pred["points"][i], pred["local_points"][i], pred["conf"][i], focal[i], poses[i], raw[i]
        )
        for i in range(raw.shape[0])
    ]


def encode_views(
    backbone: OnlineBackbone,
    images: Sequence[torch.Tensor],
    normalized: bool = False,
    max_batch: int | None = None,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """images[i] (3, H_i, W_i) in [0, 1] (or [-1, 1] with normalized) -> [(tokens (T, D), pos (T, 2))]."""
    encoded: list = [None] * len(images)
    for idx in group_by_size([tuple(im.shape[-2:]) for im in images], max_batch):
        batch = torch.stack([images[i] for i in idx])[None]
        enc = backbone.encode_normalized(batch) if normalized else backbone.encode(batch)
        for j, i in enumerate(idx):
            encoded[i] = (enc.tokens[0, j], enc.pos[0, j])
    return encoded


def _groups(
    encoded, sizes, indices: list[int], max_batch: int | None
) -> tuple[list[DecoderGroup], list[int]]:
    """Decoder groups for views `indices` and the view index of each call position."""
    groups, call_order = [], []
    for local in group_by_size([sizes[i] for i in indices], max_batch):
        ids = [indices[j] for j in local]
        tokens = torch.stack([encoded[i][0] for i in ids])[None]
        pos = torch.stack([encoded[i][1] for i in ids])[None]
        groups.append(DecoderGroup(tokens, pos, tuple(sizes[ids[0]])))
        call_order.extend(ids)
    return groups, call_order


@torch.no_grad()
def inference_multi_ar(
    backbone: OnlineBackbone,
    encoded: Sequence[tuple[torch.Tensor, torch.Tensor]],
    sizes: Sequence[tuple[int, int]],
    mem_batches: Sequence[int],
    to_render: Sequence[int] | None = None,
    num_refinements: int = 0,
    max_batch: int | None = None,
) -> tuple[dict[int, ViewPrediction], dict[int, ViewPrediction], Memory]:
    """Official `inference_multi_ar` on views already in processing order.

    encoded[i]: (tokens (T_i, D_enc), pos (T_i, 2)); sizes[i]: (H_i, W_i). The first
    sum(mem_batches) views update the memory. Returns (memory-pass predictions, render
    predictions of `to_render` (default: all views), final memory), keyed by view index.
    """
    activation = backbone.config.pointmap_activation
    bounds = np.cumsum([0, *mem_batches]).tolist()
    label_of_view: dict[int, int] = {}
    memory_pass: dict[int, ViewPrediction] = {}

    def update(indices: list[int], memory: Memory | None) -> Memory:
        groups, call_order = _groups(encoded, sizes, indices, max_batch)
        replay = all(i in label_of_view for i in indices)
        out = backbone.decode_groups(groups, memory, replay=replay)
        if replay:
            for position, view in enumerate(call_order):
                if label_of_view[view] == 0:
                    continue  # the reference view is never overwritten
                take = out.new_token_views == position
                memory.overwrite_image_tokens(label_of_view[view], [t[:, take] for t in out.new_tokens])
        else:
            first_label = memory.num_images if memory is not None else 0
            memory = out.memory
            for position, view in enumerate(call_order):
                label_of_view[view] = first_label + position
        position = 0
        for raw in out.raw:
            for pred in _predict(raw[0], activation):
                memory_pass[call_order[position]] = pred
                position += 1
        return memory

    def render(ids: list[int], memory: Memory) -> list[tuple[int, ViewPrediction]]:
        groups, call_order = _groups(encoded, sizes, ids, None)
        out = backbone.decode_groups(groups, memory, render=True)
        return list(zip(call_order, _predict(out.raw[0][0], activation)))

    if not mem_batches:
        raise ValueError("mem_batches must add at least one view to the memory")
    render_ids = list(range(len(encoded))) if to_render is None else list(to_render)
    render_sizes = [sizes[i] for i in render_ids]
    chunks = [[render_ids[j] for j in local] for local in group_by_size(render_sizes, max_batch)]
    update_batches = [list(range(start, stop)) for start, stop in zip(bounds[:-1], bounds[1:])]
    memory, rendered_chunks = run_online_loop(update_batches, chunks, update, render, num_refinements)
    rendered = {view: pred for chunk in rendered_chunks for view, pred in chunk}
    return memory_pass, rendered, memory


def reconstruct_offline(
    backbone: OnlineBackbone,
    images: Sequence[torch.Tensor],
    num_mem_images: int,
    init_num_images: int = 2,
    batch_num_views: int = 1,
    num_refinements: int = 0,
    render_once: bool = False,
    normalized: bool = False,
    max_batch: int | None = None,
) -> OfflineResult:
    """Official 'linseq' offline reconstruction of `images[i]` (3, H_i, W_i), in [0, 1] unless
    `normalized` (then [-1, 1]). Results are keyed by input index."""
    n = len(images)
    if n == 0:
        raise ValueError("no images to reconstruct")
    keyframes = official_keyframes(n, num_mem_images)
    rest = sorted(set(range(n)) - set(keyframes))
    order = keyframes + rest
    encoded = encode_views(backbone, [images[i] for i in order], normalized, max_batch)
    sizes = [tuple(images[i].shape[-2:]) for i in order]
    batches = memory_batches(len(keyframes), init_num_images, batch_num_views)
    to_render = list(range(len(keyframes), n)) if render_once else None
    first, rendered, memory = inference_multi_ar(
        backbone, encoded, sizes, batches, to_render, num_refinements, max_batch
    )
    if render_once:
        rendered = {**first, **rendered}
    return OfflineResult(
        views={order[k]: v for k, v in rendered.items()},
        memory_pass={order[k]: v for k, v in first.items()},
        keyframes=keyframes,
        order=order,
        memory=memory,
    )
