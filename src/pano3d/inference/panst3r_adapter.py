"""A converted PanSt3R behind the online `Pano3D` interface (`update` / `render`), for streaming.

`pano3d predict --stream` (`pano3d.inference.streaming`) drives a model through
`update(keyframes) -> (memory, out)` and `render(frames, memory, queries) -> out`, with
`out.geometry.{points, local_points, conf}` (1, N, H, W, ...) and `out.segmentation.{queries,
class_logits (1, K, C + 1), mask_logits (1, K, N, h, w)}`. This adapter provides exactly that on
top of PanSt3R's own steps (memory of the keyframes in batches [2, 1, ...], joint mask transformer
on the keyframes, prediction heads with the keyframe queries for every other frame).

Streaming post-processes chunk by chunk with pano3d's panoptic inference (the official PanSt3R
post-processing needs the whole sequence at once): PanSt3R's sigmoid class logits get a zero
no-object column, so a query's softmax score over [its classes | no object] is close to its sigmoid
score when one class dominates. Images come in [0, 1] (mapped to PanSt3R's [-1, 1] here).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import torch
from torch import nn

from pano3d.backbones.online.offline import encode_views, official_keyframes
from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.inference.panst3r import DEFAULT_RESOLUTION, text_encoder_spec
from pano3d.panst3r.inference import build_memory, render_view, stack_order
from pano3d.panst3r.model import PanSt3R
from pano3d.text.panst3r_tower import TEMPLATES


@dataclass
class AdapterOutput:
    geometry: SimpleNamespace
    segmentation: SimpleNamespace


def _with_no_object(logits: torch.Tensor) -> torch.Tensor:
    """(K, C) sigmoid logits -> (1, K, C + 1) with a zero no-object column."""
    return torch.cat((logits, torch.zeros(len(logits), 1, dtype=logits.dtype)), dim=1)[None]


class PanSt3RAdapter(nn.Module):
    """`Pano3D`-like online model over a `PanSt3R` (module doc)."""

    def __init__(self, model: PanSt3R) -> None:
        super().__init__()
        self.panst3r = model
        self.config = SimpleNamespace(
            backbone="online",
            min_confidence=None,
            head=SimpleNamespace(
                text_encoder=text_encoder_spec(model),
                text_template=TEMPLATES[model.config.decoder.text_encoder][0],
            ),
        )

    @property
    def class_names(self) -> list[str]:
        return list(self.panst3r.config.class_names)

    @property
    def thing_classes(self) -> list[bool]:
        return [True] * len(self.panst3r.config.class_names)

    @property
    def patch_size(self) -> int:
        return self.panst3r.config.backbone.patch_size

    @property
    def default_resolution(self) -> int:
        return DEFAULT_RESOLUTION

    @property
    def logit_scale(self) -> float:
        return float(self.panst3r.panoptic_decoder.mask_transformer.cls_logit_scale.exp())

    def _geometry(self, raws: list[torch.Tensor]) -> SimpleNamespace:
        g = postprocess_raw(torch.stack(raws)[None], self.panst3r.config.backbone.pointmap_activation)
        return SimpleNamespace(points=g["points"], local_points=g["local_points"], conf=g["conf"])

    @torch.no_grad()
    def update(self, images: torch.Tensor):
        """images (1, N, 3, H, W) in [0, 1] (all of them keyframes) -> (memory, AdapterOutput)."""
        model = self.panst3r
        views = list(images[0] * 2.0 - 1.0)
        encoded = encode_views(model.backbone, views, normalized=True, max_batch=1)
        sizes = [tuple(v.shape[-2:]) for v in views]
        keyframes = official_keyframes(len(views), len(views))
        memory = build_memory(model, encoded, sizes, keyframes)
        order = stack_order(sizes, keyframes)
        rendered = {v: render_view(model, memory, views[v], encoded[v]) for v in order}
        feats = [rendered[v][1] for v in order]
        out = model.panoptic_decoder.mask_transformer(
            [f[0] for f in feats], [f[1] for f in feats], [f[2] for f in feats], model.class_embeddings
        )
        masks = {v: out["pred_masks"][k][0] for k, v in enumerate(order)}
        native = [masks[v].transpose(-1, -2) if rendered[v][1][3] else masks[v] for v in keyframes]
        segmentation = SimpleNamespace(
            queries=out["out_queries"],
            class_logits=_with_no_object(out["pred_logits"][0]),
            mask_logits=torch.stack(native, dim=1)[None],
            query_embeddings=None,
        )
        return memory, AdapterOutput(self._geometry([rendered[v][0] for v in keyframes]), segmentation)

    @torch.no_grad()
    def render(self, images: torch.Tensor, memory, queries: torch.Tensor) -> AdapterOutput:
        """images (1, N, 3, H, W) in [0, 1] -> AdapterOutput with mask logits from `queries`."""
        model = self.panst3r
        views = list(images[0] * 2.0 - 1.0)
        encoded = encode_views(model.backbone, views, normalized=True, max_batch=1)
        heads = model.panoptic_decoder.mask_transformer.heads
        raws, masks = [], []
        for view, enc in zip(views, encoded):
            raw, (_, _, mask_features, transposed) = render_view(model, memory, view, enc, with_memory=False)
            mask = heads(queries, [mask_features], model.class_embeddings)[1][0][0]
            raws.append(raw)
            masks.append(mask.transpose(-1, -2) if transposed else mask)
        logits = heads(queries, [], model.class_embeddings)[0][0]
        segmentation = SimpleNamespace(
            queries=queries, class_logits=_with_no_object(logits), mask_logits=torch.stack(masks, dim=1)[None]
        )
        return AdapterOutput(self._geometry(raws), segmentation)
