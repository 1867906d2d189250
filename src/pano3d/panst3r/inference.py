"""PanSt3R multi-view inference (official `PanSt3R.forward_inference_multi_ar`, linspace keyframes).

1. Every view through the MUSt3R encoder (one view per call).
2. Keyframes `linspace(0, N-1, k)`; processing order keyframes then the others.
3. Memory from the keyframes in batches [2, 1, 1, ...]; inside a batch views are grouped by
   image size in sorted (H, W) order (landscape before portrait), one view per group.
4. Keyframes rendered against the memory (same size-sorted order), DINOv2, per-view features,
   then one mask-transformer pass over all keyframes jointly.
5. Every other view rendered against the keyframe memory; its masks come from the prediction
   heads applied to the keyframe output queries (no attention). Class logits are the keyframes'.

Outputs are returned in input order. Differences from the official outputs (documented in
docs/panst3r.md): raw pointmaps of portrait views are in the native (H, W) layout (official:
transposed, (W, H)); mask logits are in the layout `config.portrait` gives, with
`PanSt3ROutput.native_masks()` for the native layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from pano3d.backbones.online.decoder import DecoderGroup
from pano3d.backbones.online.memory import Memory
from pano3d.backbones.online.offline import encode_views, group_by_size, memory_batches, official_keyframes


@dataclass
class PanSt3ROutput:
    """raw[i] (H_i, W_i, 7) pointmap head output (native layout); pred_logits (Q, C) sigmoid class
    logits; pred_masks[i] (Q, h_i, w_i) mask logits at stride 2, transposed where
    `masks_transposed[i]`; out_queries (Q, D); keyframes (input indices); memory."""

    raw: list[torch.Tensor]
    pred_logits: torch.Tensor
    pred_masks: list[torch.Tensor]
    masks_transposed: list[bool]
    out_queries: torch.Tensor
    keyframes: list[int]
    memory: Memory

    def native_masks(self) -> list[torch.Tensor]:
        """pred_masks in the native (H_i/2, W_i/2) layout of every view."""
        return [m.transpose(-1, -2) if t else m for m, t in zip(self.pred_masks, self.masks_transposed)]


def _group(encoded, index: int, size) -> DecoderGroup:
    tokens, pos = encoded[index]
    return DecoderGroup(tokens[None, None], pos[None, None], tuple(size))


def build_memory(model, encoded, sizes, views: Sequence[int]) -> Memory:
    """Memory of views `views` (keyframes, in order) in batches [2, 1, 1, ...], each batch grouped
    by image size in sorted (H, W) order, one view per group (official `inference_multi_ar`)."""
    memory = None
    start = 0
    for count in memory_batches(len(views)):
        batch = list(views[start : start + count])
        start += count
        order = [batch[g[0]] for g in group_by_size([sizes[i] for i in batch], 1)]
        memory = model.backbone.decode_groups([_group(encoded, v, sizes[v]) for v in order], memory).memory
    return memory


def stack_order(sizes, views: Sequence[int]) -> list[int]:
    """`views` grouped by image size in sorted (H, W) order (official `stack_views`, max_bs=1)."""
    return [views[g[0]] for g in group_by_size([sizes[i] for i in views], 1)]


def render_view(
    model, memory: Memory, image: torch.Tensor, encoded_view, trace=None, key: str = "", with_memory=True
):
    """One view rendered against `memory` -> (raw (H, W, 7), `PanSt3R.view_features` tuple;
    `with_memory` False: its mask-transformer memory is not computed)."""
    tokens, pos = encoded_view
    group = DecoderGroup(tokens[None, None], pos[None, None], tuple(image.shape[-2:]))
    out = model.backbone.decode_groups([group], memory, render=True)
    dec = out.features[0][-1][0, 0]
    if trace is not None:
        trace[f"enc/{key}"] = tokens
        trace[f"dec/{key}"] = dec
    return out.raw[0][0, 0], model.view_features(tokens, pos, dec, image, trace, key, with_memory)


@torch.no_grad()
def predict_multi_view(
    model, images: Sequence[torch.Tensor], num_keyframes: int, class_embeddings: torch.Tensor, trace=None
) -> PanSt3ROutput:
    """See the module docstring. images[i] (3, H_i, W_i) in [-1, 1]; class_embeddings (C, lang_dim)."""
    n = len(images)
    if n == 0:
        raise ValueError("no images")
    encoded = encode_views(model.backbone, list(images), normalized=True, max_batch=1)
    sizes = [tuple(im.shape[-2:]) for im in images]
    keyframes = official_keyframes(n, num_keyframes)
    others = sorted(set(range(n)) - set(keyframes))
    memory = build_memory(model, encoded, sizes, keyframes)

    raw: list = [None] * n
    masks: list = [None] * n
    transposed: list = [False] * n
    stacked = stack_order(sizes, keyframes)
    feats = []
    for view in stacked:
        raw[view], f = render_view(model, memory, images[view], encoded[view], trace, str(view))
        feats.append(f)
    out = model.panoptic_decoder.mask_transformer(
        [f[0] for f in feats], [f[1] for f in feats], [f[2] for f in feats], class_embeddings
    )
    for k, view in enumerate(stacked):
        masks[view] = out["pred_masks"][k][0]
        transposed[view] = feats[k][3]
    queries = out["out_queries"]
    heads = model.panoptic_decoder.mask_transformer.heads
    for view in others:
        raw[view], (_, _, mask_features, transposed[view]) = render_view(
            model, memory, images[view], encoded[view], trace, str(view), with_memory=False
        )
        masks[view] = heads(queries, [mask_features], class_embeddings)[1][0][0]
    if trace is not None:
        trace["aux_logits"] = [a["pred_logits"][0] for a in out["aux_outputs"]]
    return PanSt3ROutput(raw, out["pred_logits"][0], masks, transposed, queries[:, 0], keyframes, memory)
