"""`pano3d predict` on a converted PanSt3R folder: frames -> PanSt3R -> its post-processing -> `Prediction`.

1. Frames are cropped / resized to the 512 family (`--resolution` overrides) and mapped to [-1, 1].
2. `PanSt3R.predict`: linspace keyframes (`--keyframes`), memory, render, mask transformer.
3. Mask logits in the native layout of every view (the official v1 code resizes the transposed
   logits of portrait views without transposing them back; corrected here), then the official
   post-processing of the folder (`postprocess`, standard_v1 / standard_v2 / qubo, seeded).
4. A `Prediction` with every pano3d output: points and confidence (NORM_EXP head), cameras from
   the pointmaps, depth, per-pixel semantic (the segment's class) and instance ids (shared by all
   frames), segments with their 3D extents, and the query data for `pano3d query`: query
   embeddings = L2-normalised `lang_embed` outputs, logit scale = exp(cls_logit_scale), class
   logits with a zero no-object column (so a single text's relevance is PanSt3R's sigmoid score).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.classes import load_class_set
from pano3d.errors import UserError
from pano3d.inference.inputs import InputFrames
from pano3d.inference.predictor import cameras_from_geometry, resolve_run_precision
from pano3d.inference.resize import online_target_size, prepare_frames
from pano3d.panst3r.inference import PanSt3ROutput
from pano3d.panst3r.model import PanSt3R
from pano3d.panst3r.postprocess import PanopticResult, panoptic_postprocess
from pano3d.prediction import Prediction, Segment, resolve_min_confidence
from pano3d.prediction.segments import segment_geometry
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


def query_data(model: PanSt3R, queries: torch.Tensor, logits: torch.Tensor) -> dict:
    """queries (K, D), logits (K, C) -> the Prediction query fields (see the module doc)."""
    head = model.panoptic_decoder.mask_transformer
    lang = head.lang_embed(head.decoder_norm(queries)).cpu()
    lang = lang / (lang.norm(dim=-1, keepdim=True) + 1e-7)
    return {
        "query_embeddings": lang.float().numpy(),
        "logit_scale": float(head.cls_logit_scale.exp()),
        "query_class_logits": torch.cat((logits, torch.zeros(len(logits), 1)), dim=1).float().numpy(),
        "query_scores": logits.sigmoid().max(-1).values.float().numpy(),
    }


@dataclass
class PanSt3RRun:
    """output: `PanSt3ROutput` on the CPU; queries (Q, D) on the model's device; masks[v]
    (Q, H_v/2, W_v/2) native-layout mask logits; panoptic: the post-processing result; geometry:
    `postprocess_raw` of the pointmaps ("points", "local_points", "conf", (N, H, W, ...))."""

    output: PanSt3ROutput
    queries: torch.Tensor
    masks: list[torch.Tensor]
    panoptic: PanopticResult
    geometry: dict


@torch.no_grad()
def run_panst3r(
    model: PanSt3R,
    images: list[torch.Tensor],
    keyframes: int,
    embeddings: torch.Tensor,
    method: str,
    seed: int = 0,
) -> PanSt3RRun:
    """images[i] (3, H, W) in [-1, 1], all one size -> model, post-processing `method`, pointmaps."""
    out = model.predict(images, keyframes, class_embeddings=embeddings)
    queries = out.out_queries
    out.raw, out.pred_masks = [r.cpu() for r in out.raw], [m.cpu() for m in out.pred_masks]
    out.pred_logits, out.out_queries = out.pred_logits.cpu(), out.out_queries.cpu()
    masks = out.native_masks()
    sizes = [tuple(im.shape[-2:]) for im in images]
    result = panoptic_postprocess(method, out.pred_logits, masks, sizes, seed=seed)
    geometry = postprocess_raw(torch.stack(out.raw), model.config.backbone.pointmap_activation)
    return PanSt3RRun(out, queries, masks, result, geometry)


@torch.no_grad()
def predict_panst3r(model: PanSt3R, frames, options, method: str | None = None, seed: int = 0):
    """frames: `InputFrames` (or a list of (H, W, 3) uint8) -> `Prediction`. options: `PredictOptions`."""
    if isinstance(frames, InputFrames):
        images, names, notes = frames.images, list(frames.names), list(frames.notes)
    else:
        images, notes = list(frames), []
        names = [f"{i:06d}" for i in range(len(images))]
    if not images:
        raise UserError("no frames to predict on")
    model = model.eval()
    class_names, embeddings = list(model.config.class_names), model.class_embeddings
    if options.classes:
        class_names, embeddings = swap_classes(model, options.classes)
    if not class_names:
        raise UserError(
            "this PanSt3R folder holds no class embeddings; re-convert it with --text-encoder, "
            "or pass --classes (needs the text encoder folder)"
        )
    resolution = options.resolution or DEFAULT_RESOLUTION
    crop = bool(getattr(options, "crop", False))
    size = target_size(*images[0].shape[:2], resolution, model.config.backbone.patch_size, crop)
    resized, _, resize_notes = prepare_frames(images, size, crop)
    notes += resize_notes
    tensor = torch.from_numpy(resized).permute(0, 3, 1, 2).float().div(255.0).mul(2.0).sub(1.0)
    keyframes = min(options.keyframes, len(resized))
    device = model.class_embeddings.device
    method = method or model.config.postprocess
    # PanSt3R's parity is measured in float32: `auto` picks the fastest float32 linear kernel here
    requested = "fp32" if options.precision == "auto" else options.precision
    grid = (size[0] // model.config.backbone.patch_size, size[1] // model.config.backbone.patch_size)
    precision = resolve_run_precision(model, requested, device, grid, min(len(resized), 8))
    notes += precision.notes
    with precision.applied(model), precision.autocast():
        run = run_panst3r(model, list(tensor.to(device)), keyframes, embeddings.to(device), method, seed)
    out, result, geometry = run.output, run.panoptic, run.geometry
    notes.append(f"PanSt3R: {len(out.keyframes)} keyframes (linspace) of {len(resized)} frames, {method}")
    masks = run.masks
    intrinsics, poses = cameras_from_geometry(geometry["local_points"], geometry["points"], geometry["conf"])
    instance = torch.stack(result.pan).to(torch.int32).numpy()
    semantic = np.full(instance.shape, -1, np.int32)
    scores = out.pred_logits.sigmoid().max(-1).values
    segments = []
    for seg in result.segments:
        query = int(seg["query_id"])
        if method == "qubo":  # official query_id = index among the selected queries
            query = result.selected[query]
        semantic[instance == seg["id"]] = seg["category_id"]
        segments.append(
            Segment(
                id=int(seg["id"]), class_id=int(seg["category_id"]),
                class_name=class_names[seg["category_id"]], is_thing=True,
                score=float(scores[query]), query_indices=[query],
                pixel_count=int((instance == seg["id"]).sum()),
            )
        )  # fmt: skip
    points = geometry["points"].numpy()
    confidence = geometry["conf"].numpy()
    threshold = resolve_min_confidence(options.postprocess.min_confidence)
    config = replace(options.postprocess, min_confidence=threshold)
    valid = confidence >= config.min_confidence
    segments = segment_geometry(segments, instance[valid], points[valid])
    mask_logits = torch.stack(masks, dim=1).to(torch.float16).numpy()
    return Prediction(
        images=np.ascontiguousarray(resized, np.uint8),
        points=points,
        confidence=confidence,
        camera_poses=poses.float().numpy(),
        intrinsics=intrinsics.float().numpy(),
        semantic=semantic,
        instance=instance,
        segments=segments,
        class_names=class_names,
        is_thing=np.ones(len(class_names), bool),
        frame_names=names,
        query_mask_logits=mask_logits,
        notes=notes,
        min_confidence=config.min_confidence,
        text_encoder=text_encoder_spec(model),
        text_template=TEMPLATES[model.config.decoder.text_encoder][0],
        depth=geometry["local_points"][..., 2].numpy(),
        **query_data(model, run.queries, out.pred_logits),
    )
