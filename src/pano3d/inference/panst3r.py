"""Converted PanSt3R folders (`pano3d convert panst3r`): their runner and their post-processing.

1. Frames are cropped / resized to the 512 family (`--resolution` overrides) and mapped to [-1, 1].
2. `PanSt3RRunner` (the `inference.runner` interface): the official multi-view order of
   `panst3r.inference` (linspace keyframes `--keyframes`, memory, keyframes rendered and through
   the joint mask transformer, every other frame through the prediction heads with the keyframe
   queries). A keyframe's result is the one of the keyframe pass, in a stream too.
3. Every chunk through the shared chunk post-processor (`inference.chunks`) and clean-up
   (`inference.cleanup`), like every model kind.
4. Mask logits in the native layout of every view (the official v1 code resizes the transposed
   logits of portrait views without transposing them back; corrected here), then the official
   post-processing of the folder (`postprocess`, standard_v1 / standard_v2 / qubo, seeded); a
   stream runs standard_v1 / v2 pass by pass over its frame files (`inference.panst3r_stream`),
   with the same result.
5. A `Prediction` with every pano3d output: points and confidence (NORM_EXP head), cameras from
   the pointmaps, depth, per-pixel semantic (the segment's class) and instance ids (shared by all
   frames), segments with their 3D extents, and the query data for `pano3d query`: query
   embeddings = L2-normalised `lang_embed` outputs, logit scale = exp(cls_logit_scale), class
   logits with a zero no-object column (so a single text's relevance is PanSt3R's sigmoid score).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch

from pano3d.backbones.online.offline import encode_views, official_keyframes
from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.classes import load_class_set
from pano3d.errors import UserError
from pano3d.inference.cleanup import clean_sequence
from pano3d.inference.options import PredictOptions
from pano3d.inference.panst3r_stream import PanSt3RStreamSegmenter
from pano3d.inference.postprocess import ModelOutputs, PostprocessConfig
from pano3d.inference.resize import online_target_size
from pano3d.inference.runner import KeyState, RawChunk, Runner
from pano3d.panst3r.inference import build_memory, render_view, stack_order
from pano3d.panst3r.model import PanSt3R
from pano3d.panst3r.postprocess import PanopticResult, panoptic_postprocess
from pano3d.prediction import Prediction, Segment, kept_points
from pano3d.prediction.segments import segment_geometry
from pano3d.runtime.precision import Precision
from pano3d.text.cache import embed_texts
from pano3d.text.panst3r_tower import TEMPLATES

DEFAULT_RESOLUTION = 512


def target_size(height: int, width: int, resolution: int, patch: int, crop: bool = False) -> tuple[int, int]:
    """512: the MUSt3R 512 family (`online_target_size`; `crop` gives its centre-cropped official
    shapes); other values keep the frame's aspect ratio with the long side `resolution` and both
    sides multiples of `patch` (PanSt3R is not square)."""
    if resolution == 512:
        return online_target_size(height, width, resolution, patch, crop)
    online_target_size(height, width, resolution, patch)  # range check
    long_side = max(patch, round(resolution / patch) * patch)
    short_side = max(patch, round(min(height, width) / max(height, width) * long_side / patch) * patch)
    return (long_side, short_side) if height > width else (short_side, long_side)


def text_encoder_spec(model: PanSt3R) -> str:
    """The `pano3d.text` spec of the model's text tower ("" when the folder does not record it)."""
    folder = model.config.text_encoder_folder
    return f"panst3r:{model.config.decoder.text_encoder}:{folder}" if folder else ""


def swap_classes(model: PanSt3R, spec: str) -> tuple[list[str], torch.Tensor]:
    """A class set name or file -> (names, embeddings) from the model's text tower."""
    encoder = text_encoder_spec(model)
    if not encoder:
        raise UserError(
            "this PanSt3R folder does not record its text encoder folder; re-convert it with --text-encoder"
        )
    names = list(load_class_set(spec).names)
    template = TEMPLATES[model.config.decoder.text_encoder][0]
    return names, torch.from_numpy(embed_texts(names, encoder, template))


class PanSt3RRunner(Runner):
    """A converted PanSt3R (`pano3d convert panst3r`), in the official multi-view order (module doc).
    Frames in [-1, 1]; `auto` precision is float32 (its parity is measured in float32)."""

    kind = "panst3r"
    mask_dtype = torch.float32  # its official post-processing reads float32 logits

    def __init__(self, model: PanSt3R, options: PredictOptions) -> None:
        super().__init__(model, options)
        self.device = model.class_embeddings.device
        self.class_names, self.embeddings = list(model.config.class_names), model.class_embeddings
        if options.classes:
            self.class_names, self.embeddings = swap_classes(model, options.classes)
        if not self.class_names:
            raise UserError(
                "this PanSt3R folder holds no class embeddings; re-convert it with --text-encoder, "
                "or pass --classes (needs the text encoder folder)"
            )
        self.embeddings = self.embeddings.to(self.device)
        self.is_thing = np.ones(len(self.class_names), bool)
        self.text_encoder = text_encoder_spec(model)
        self.text_template = TEMPLATES[model.config.decoder.text_encoder][0]
        self.method = model.config.postprocess  # "standard_v1" | "standard_v2" | "qubo"
        self.seed = 0  # QUBO's annealing

    @property
    def patch_size(self) -> int:
        return self.model.config.backbone.patch_size

    def requested_precision(self) -> str:
        return "fp32" if self.options.precision == "auto" else self.options.precision

    @contextlib.contextmanager
    def running(self, size: tuple[int, int], batch: int) -> Iterator[Precision]:
        with super().running(size, min(batch, 8)) as precision, precision.autocast():
            yield precision

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        resolution = self.options.resolution or DEFAULT_RESOLUTION
        return target_size(height, width, resolution, self.patch_size, self.options.crop)

    def keyframes(self, num_frames: int) -> list[int]:
        return official_keyframes(num_frames, self.options.keyframes)

    def keyframe_note(self, num_keyframes: int, num_frames: int) -> str:
        return f"PanSt3R: {num_keyframes} keyframes (linspace) of {num_frames} frames, {self.method}"

    def _views(self, images: np.ndarray) -> list[torch.Tensor]:
        tensor = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
        return list(tensor.div(255.0).mul(2.0).sub(1.0).to(self.device))

    def _geometry(self, raws: list[torch.Tensor]) -> dict:
        return postprocess_raw(torch.stack(raws), self.model.config.backbone.pointmap_activation)

    def update(self, images: np.ndarray, keyframes: list[int] | None) -> KeyState:
        """Official steps 1-4 (`panst3r.inference`) on the keyframes, in their order; their
        results are kept for `render` (unless their frame numbers are unknown: None)."""
        model, views = self.model, self._views(images)
        encoded = encode_views(model.backbone, views, normalized=True, max_batch=1)
        sizes = [tuple(v.shape[-2:]) for v in views]
        order = list(range(len(views)))
        memory = build_memory(model, encoded, sizes, order)
        stacked = stack_order(sizes, order)
        rendered = {v: render_view(model, memory, views[v], encoded[v]) for v in stacked}
        feats = [rendered[v][1] for v in stacked]
        out = model.panoptic_decoder.mask_transformer(
            [f[0] for f in feats], [f[1] for f in feats], [f[2] for f in feats], self.embeddings
        )
        cached = {}
        for k, v in enumerate(stacked if keyframes is not None else []):
            mask = out["pred_masks"][k][0]
            cached[keyframes[v]] = (
                rendered[v][0].cpu(),
                (mask.transpose(-1, -2) if feats[k][3] else mask).cpu(),
            )
        queries = out["out_queries"]
        logits = out["pred_logits"][0].cpu()
        arrays = self._query_arrays(queries[:, 0], logits)
        with_no_object = torch.cat((logits, torch.zeros(len(logits), 1)), dim=1).float()
        return KeyState(keyframes, with_no_object, arrays, inner=(memory, queries), cached=cached)

    def _query_arrays(self, queries: torch.Tensor, logits: torch.Tensor) -> dict:
        """queries (K, D), sigmoid logits (K, C): embeddings = L2-normalised `lang_embed`, scale =
        exp(cls_logit_scale), class logits with a zero no-object column, scores = max sigmoid."""
        head = self.model.panoptic_decoder.mask_transformer
        lang = head.lang_embed(head.decoder_norm(queries)).cpu()
        lang = lang / (lang.norm(dim=-1, keepdim=True) + 1e-7)
        return {
            "query_embeddings": lang.float().numpy(),
            "logit_scale": float(head.cls_logit_scale.exp()),
            "query_class_logits": torch.cat((logits, torch.zeros(len(logits), 1)), dim=1).float().numpy(),
            "query_scores": logits.sigmoid().max(-1).values.float().numpy(),
        }

    def render(self, images: np.ndarray, frames: list[int], state: KeyState) -> RawChunk:
        """Keyframes: their keyframe-pass result; other frames: rendered without memory update,
        masks from the prediction heads with the keyframe queries (official step 5)."""
        model = self.model
        memory, queries = state.inner
        heads = model.panoptic_decoder.mask_transformer.heads
        todo = [i for i, frame in enumerate(frames) if frame not in state.cached]
        views = self._views(images[todo]) if todo else []
        encoded = encode_views(model.backbone, views, normalized=True, max_batch=1) if todo else []
        fresh = {}
        for i, view, enc in zip(todo, views, encoded):
            raw, (_, _, mask_features, transposed) = render_view(model, memory, view, enc, with_memory=False)
            mask = heads(queries, [mask_features], self.embeddings)[1][0][0]
            fresh[i] = (raw.cpu(), (mask.transpose(-1, -2) if transposed else mask).cpu())
        parts = [fresh[i] if i in fresh else state.cached[frame] for i, frame in enumerate(frames)]
        geometry = self._geometry([raw for raw, _ in parts])
        masks = torch.stack([mask.float() for _, mask in parts], dim=1)
        return RawChunk(
            geometry["points"], geometry["local_points"], geometry["conf"], masks, reconcile=False
        )

    def stream_segmenter(self, state: KeyState, size: tuple[int, int], config: PostprocessConfig):
        """The official standard post-processing, pass by pass over the stream."""
        scores = state.query_arrays["query_scores"]
        return PanSt3RStreamSegmenter(state.class_logits[:, :-1], self.method, scores, self.class_names)

    def sequence_prediction(
        self, outputs: ModelOutputs, state: KeyState, images: np.ndarray, names: list[str],
        notes: list[str], config: PostprocessConfig,
    ) -> Prediction:  # fmt: skip
        """The whole sequence's `Prediction`: the official post-processing of the folder."""
        masks = list(outputs.mask_logits.float().unbind(1))  # [v] (Q, h, w) native layout
        logits = state.class_logits[:, :-1]
        size = tuple(images.shape[1:3])
        result = panoptic_postprocess(self.method, logits, masks, [size] * len(masks), seed=self.seed)
        instance = torch.stack(result.pan).to(torch.int32).numpy()
        segments = official_segments(
            result, self.method, state.query_arrays["query_scores"], self.class_names
        )
        return panst3r_prediction(self, outputs, state, images, names, notes, config, instance, segments)


def official_segments(
    result: PanopticResult, method: str, scores: np.ndarray, class_names: list[str]
) -> list[Segment]:
    """The official segments as `Segment`s (pixel counts filled by `panst3r_prediction`)."""
    segments = []
    for seg in result.segments:
        query = int(seg["query_id"])
        if method == "qubo":  # official query_id = index among the selected queries
            query = result.selected[query]
        segments.append(
            Segment(
                id=int(seg["id"]), class_id=int(seg["category_id"]),
                class_name=class_names[seg["category_id"]], is_thing=True,
                score=float(scores[query]), query_indices=[query],
            )
        )  # fmt: skip
    return segments


def segment_semantic(instance: np.ndarray, segments: list[Segment]) -> np.ndarray:
    """(..., H, W) instance ids -> semantic: each segment's class, -1 elsewhere (PanSt3R has no
    separate semantic inference)."""
    lookup = np.full(max([s.id for s in segments], default=0) + 1, -1, np.int32)
    for segment in segments:
        lookup[segment.id] = segment.class_id
    return lookup[instance]


def panst3r_prediction(
    runner: PanSt3RRunner, outputs: ModelOutputs, state: KeyState, images: np.ndarray, names: list[str],
    notes: list[str], config: PostprocessConfig, instance: np.ndarray, segments: list[Segment],
) -> Prediction:  # fmt: skip
    notes = list(notes)
    clean = clean_sequence(outputs.points.numpy(), outputs.conf.numpy(), outputs.depth.numpy(), notes)
    counts = np.bincount(instance.ravel(), minlength=max([s.id for s in segments], default=0) + 1)
    for segment in segments:
        segment.pixel_count = int(counts[segment.id])
    valid = kept_points(clean.points, clean.confidence, config.min_confidence)
    segments = segment_geometry(segments, instance[valid], clean.points[valid])
    return Prediction(
        images=np.ascontiguousarray(images, np.uint8),
        points=clean.points,
        confidence=clean.confidence,
        camera_poses=outputs.camera_poses.numpy(),
        intrinsics=outputs.intrinsics.numpy(),
        semantic=segment_semantic(instance, segments),
        instance=instance,
        segments=segments,
        class_names=list(runner.class_names),
        is_thing=np.ones(len(runner.class_names), bool),
        frame_names=list(names),
        query_mask_logits=outputs.mask_logits.to(torch.float16).numpy(),
        notes=notes,
        min_confidence=config.min_confidence,
        text_encoder=runner.text_encoder,
        text_template=runner.text_template,
        depth=clean.depth,
        **state.query_arrays,
    )
