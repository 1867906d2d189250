"""The model-level steps of the online loop (`backbones.online.loop.run_online_loop`).

Whole-sequence prediction and streaming plug these two steps into the loop that the official
MUSt3R offline sequence (`backbones.online.offline`) also runs:
1. `update_keyframes`: the keyframes (linspace, `backbones.online.keyframes`) fill the geometric
   memory and refine the object queries in one update pass.
2. `render_chunk`: any frames are rendered against that memory, starting from the keyframe query
   state, so query k is the same instance in every chunk; chunks are independent of each other.
The class of each query is read from the update pass (known before any frame is rendered).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import torch

AutocastFactory = Callable[[], contextlib.AbstractContextManager]


@dataclass
class KeyframeState:
    """After the update pass: memory (the backbone's), queries (1, K, D) to render from,
    class_logits (K, C + 1) float32, query_embeddings (K, D_text) float32 or None."""

    memory: object
    queries: torch.Tensor
    class_logits: torch.Tensor
    query_embeddings: torch.Tensor | None


@dataclass
class RenderedChunk:
    """One chunk of n frames, float32 on the model's device: points / local_points (n, H, W, 3),
    conf (n, H, W), mask_logits (K, n, h, w) (as the model returned them)."""

    points: torch.Tensor
    local_points: torch.Tensor
    conf: torch.Tensor
    mask_logits: torch.Tensor


def update_keyframes(model, keyframes: torch.Tensor, autocast: AutocastFactory) -> KeyframeState:
    """keyframes (1, k, 3, H, W) in [0, 1] on the model's device -> `KeyframeState`."""
    with autocast():
        memory, update = model.update(keyframes)
    segmentation = update.segmentation
    embeddings = segmentation.query_embeddings
    return KeyframeState(
        memory=memory,
        queries=segmentation.queries,
        class_logits=segmentation.class_logits[0].float(),
        query_embeddings=None if embeddings is None else embeddings[0].float(),
    )


def render_chunk(
    model, frames: torch.Tensor, state: KeyframeState, autocast: AutocastFactory
) -> RenderedChunk:
    """frames (1, n, 3, H, W) in [0, 1] on the model's device -> `RenderedChunk`."""
    with autocast():
        out = model.render(frames, state.memory, state.queries)
    g = out.geometry
    return RenderedChunk(
        points=g.points[0].float(),
        local_points=g.local_points[0].float(),
        conf=g.conf[0].float(),
        mask_logits=out.segmentation.mask_logits[0],
    )
