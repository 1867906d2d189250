"""The predict pipeline: frames -> Pano3D model -> `Prediction` (paper Sec. 4.1, Inference).

Online backbone: up to `keyframes` frames chosen by linspace fill the geometric memory and refine
the object queries (update phase); then every frame is rendered against that memory in chunks of
`render_chunk` frames, each chunk starting from the keyframe query state, so query k is the same
instance in every frame. The class of each query is read from the keyframe (update) pass: it is
known before any frame is rendered, the same for every chunk, and so lets chunks be processed
independently. All-to-all backbone: all frames in one forward pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from pano3d.backbones.online.keyframes import linspace_keyframes
from pano3d.backbones.online.loop import frame_chunks, run_online_loop
from pano3d.classes import load_class_set
from pano3d.errors import UserError
from pano3d.geometry.cameras import default_focal, estimate_focal, intrinsics_from_focal
from pano3d.geometry.lifting import reconcile_points, robust_camera_poses
from pano3d.inference.inputs import InputFrames, collect_inputs
from pano3d.inference.online import render_chunk, update_keyframes
from pano3d.inference.postprocess import ModelOutputs, PostprocessConfig, build_prediction
from pano3d.inference.resize import all_to_all_target_size, online_target_size, prepare_frames
from pano3d.prediction import Prediction, resolve_min_confidence
from pano3d.refine import RefineOptions, refine_prediction
from pano3d.runtime.precision import Precision as RunPrecision
from pano3d.runtime.precision import resolve_precision
from pano3d.runtime.workload import model_workload
from pano3d.text.cache import embed_texts

Precision = Literal["auto", "fp32", "bf16", "int8"]


@dataclass
class PredictOptions:
    """keyframes: memory frames of the online backbone (linspace; paper: up to 20).
    render_chunk: frames rendered per call (bounds activation memory, not the result).
    resolution: online backbone input side (224, 512 family, or any multiple of the patch size);
      None = the resolution the model was trained at.
    max_pixels: all-to-all pixel budget per frame (Pi3's loader uses 255,000).
    max_tokens_all_to_all: refuse all-to-all requests above this many tokens (global attention).
    precision: "auto" = the fastest of fp32 / bf16 / int8 within its error bound, measured once per
      machine and model shape (`pano3d.runtime.precision`); "int8" = dynamic int8 linears (CPU).
    classes: a class set name or file replacing the model's classes (open vocabulary), or None.
    crop: centre-crop frames (online: to R x R) instead of resizing them whole (`inference.resize`).
    refine: bundle-adjust the cameras on image matches and re-lift the dense result on them
      (`pano3d.refine`, docs/refine.md); refine_options: how (None = `RefineOptions()`).
    """

    keyframes: int = 20
    render_chunk: int = 8
    resolution: int | None = None
    max_pixels: int = 255_000
    max_tokens_all_to_all: int = 200_000
    device: str = "cpu"
    precision: Precision = "auto"
    classes: str | None = None
    progress: bool = True
    crop: bool = False
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    refine: bool = False
    refine_options: RefineOptions | None = None

    def validate(self) -> None:
        if self.keyframes < 1:
            raise UserError(f"--keyframes must be >= 1, got {self.keyframes}")
        if self.render_chunk < 1:
            raise UserError(f"--render-chunk must be >= 1, got {self.render_chunk}")
        if self.resolution is not None and not 16 <= self.resolution <= 4096:
            raise UserError(f"--resolution must be between 16 and 4096 pixels, got {self.resolution}")
        if not 14 * 14 <= self.max_pixels <= 50_000_000:
            raise UserError(f"--max-pixels must be between 196 and 50,000,000, got {self.max_pixels}")


def postprocess_for(options: PredictOptions, model) -> PostprocessConfig:
    """The post-processing of a run: `options.postprocess` with its confidence threshold resolved
    against the model's recommendation (`resolve_min_confidence`) and tiles on `options.device`."""
    recommended = getattr(getattr(model, "config", None), "min_confidence", None)
    threshold = resolve_min_confidence(options.postprocess.min_confidence, recommended)
    return replace(options.postprocess, min_confidence=threshold, device=options.device)


def resolve_run_precision(
    model, requested: str, device: torch.device, grid: tuple[int, int], batch: int
) -> RunPrecision:
    """`resolve_precision` for a run of `model` on frames of `grid` patches, `batch` per call."""
    return resolve_precision(requested, device, model=model, workload=model_workload(model, grid, batch))


def cameras_from_geometry(local_points: torch.Tensor, points: torch.Tensor | None, conf: torch.Tensor | None):
    """Intrinsics (N, 3, 3) from a Weiszfeld focal per frame and c2w poses (N, 4, 4) by Procrustes."""
    height, width = local_points.shape[1:3]
    with torch.autocast(local_points.device.type, enabled=False):
        focal, degenerate = estimate_focal(local_points.float(), return_degenerate=True)
        # random or untrained weights can give focal <= 0 (DUSt3R clips at 0): fall back to 60 degrees
        fallback = torch.full_like(focal, default_focal(height, width))
        focal = torch.where(degenerate | ~torch.isfinite(focal) | (focal <= 1e-3), fallback, focal)
        intrinsics = intrinsics_from_focal(focal, height, width)
        if points is None:
            return intrinsics, None
        poses = robust_camera_poses(local_points.float(), points.float(), conf.float())
    return intrinsics, poses


class Predictor:
    """Runs a `Pano3D` model on decoded frames and post-processes the result into a `Prediction`.

    On CPU the model's linear layers run, for the duration of a prediction, on the kernel the
    precision probe measured fastest here (`pano3d.runtime.precision`: MKL, oneDNN or numpy's BLAS
    in float32; same parameters and outputs, plain `nn.Linear` again afterwards). Under bf16 their
    weights are prepacked in bf16 (10 % faster on the MUSt3R-size model at 26 frames: autocast
    would re-cast every weight for each render chunk).
    """

    def __init__(self, model, options: PredictOptions | None = None) -> None:
        self.model = model.eval()
        self.options = options or PredictOptions()  # read only: never changed here
        self.options.validate()
        self.postprocess = postprocess_for(self.options, model)
        self.device = torch.device(self.options.device)
        self.model.to(self.device)
        self.class_names = list(model.class_names)
        self.is_thing = np.asarray(model.thing_classes, bool)
        if self.options.classes:
            self._swap_classes(self.options.classes)

    # ------------------------------------------------------------------ classes
    def _swap_classes(self, spec: str) -> None:
        class_set = load_class_set(spec)
        encoder = self.model.config.head.text_encoder
        if not encoder:
            raise UserError("this model does not record its text encoder, so its classes cannot be swapped")
        embeddings = embed_texts(list(class_set.names), encoder, self.model.config.head.text_template)
        self.model.set_class_embeddings(embeddings, list(class_set.names), thing_classes=class_set.thing_mask)
        self.class_names = list(class_set.names)
        self.is_thing = np.asarray(class_set.thing_mask, bool)

    # ------------------------------------------------------------------ sizes
    def target_size(self, height: int, width: int) -> tuple[int, int]:
        config = self.model.config
        if config.backbone == "online":
            resolution = (
                self.model.default_resolution if self.options.resolution is None else self.options.resolution
            )
            return online_target_size(height, width, resolution, self.model.patch_size, self.options.crop)
        return all_to_all_target_size(height, width, self.options.max_pixels, self.model.patch_size)

    # ------------------------------------------------------------------ running
    def predict(self, frames: InputFrames | list[np.ndarray] | np.ndarray, names: list[str] | None = None):
        """frames: decoded input (any sizes) -> `Prediction` at the backbone's working resolution."""
        if isinstance(frames, InputFrames):
            images, names, notes = frames.images, frames.names, list(frames.notes)
        else:
            images, notes = list(frames), []
            names = names or [f"{i:06d}" for i in range(len(images))]
        if not images:
            raise UserError("no frames to predict on")
        size = self.target_size(*images[0].shape[:2])
        resized, _, resize_notes = prepare_frames(images, size, self.options.crop)
        notes += resize_notes
        if len(resized) == 1:
            notes.append("single view: the reconstruction is monocular (one pointmap, identity pose)")
        tensor = torch.from_numpy(resized).permute(0, 3, 1, 2).float().div_(255.0)[None]
        online = self.model.config.backbone == "online"
        patch = self.model.patch_size
        batch = min(len(resized), self.options.render_chunk) if online else len(resized)
        grid = (size[0] // patch, size[1] // patch)
        precision = resolve_run_precision(self.model, self.options.precision, self.device, grid, batch)
        notes += precision.notes
        notes.append(f"precision {precision.name} on {self.device}")
        self._autocast = precision.autocast
        with precision.applied(self.model), torch.inference_mode():
            outputs = self._run_online(tensor, notes) if online else self._run_all_to_all(tensor, notes)
        prediction = build_prediction(
            outputs, resized, list(names), self.class_names, self.is_thing, self.postprocess, notes
        )
        prediction.text_encoder = self.model.config.head.text_encoder or ""
        prediction.text_template = getattr(self.model.config.head, "text_template", "{}") or "{}"
        return prediction

    def _run_online(self, images: torch.Tensor, notes: list[str]) -> ModelOutputs:
        num_frames = images.shape[1]
        keyframes = linspace_keyframes(num_frames, self.options.keyframes)
        notes.append(f"online backbone: {len(keyframes)} keyframes (linspace) of {num_frames} frames")
        chunks = frame_chunks(num_frames, self.options.render_chunk)
        state, rendered = run_online_loop(
            [keyframes],
            tqdm(chunks, desc="render", unit="chunk", disable=not self.options.progress),
            lambda batch, _: update_keyframes(self.model, images[:, batch].to(self.device), self._autocast),
            lambda frames, state: render_chunk(
                self.model, images[:, frames.start : frames.stop].to(self.device), state, self._autocast
            ),
        )
        geometry_parts, mask_parts = [], []
        for out in rendered:
            geometry_parts.append((out.points, out.local_points, out.conf))
            mask_parts.append(out.mask_logits.to(torch.float16).cpu())
        points = torch.cat([p for p, _, _ in geometry_parts])
        local_points = torch.cat([lp for _, lp, _ in geometry_parts])
        conf = torch.cat([c for _, _, c in geometry_parts])
        intrinsics, poses = cameras_from_geometry(local_points, points, conf)
        points, replaced = reconcile_points(local_points, points, poses)
        if replaced:
            notes.append(
                f"{replaced} pixel(s) whose 3D point disagreed with their own depth were put at that depth"
            )
        return ModelOutputs(
            points=points.cpu(),
            conf=conf.cpu(),
            camera_poses=poses.cpu(),
            intrinsics=intrinsics.cpu(),
            class_logits=state.class_logits.cpu(),
            mask_logits=torch.cat(mask_parts, dim=1),
            query_embeddings=None if state.query_embeddings is None else state.query_embeddings.cpu(),
            logit_scale=self.model.logit_scale,
            depth=local_points[..., 2].cpu(),
        )

    def _run_all_to_all(self, images: torch.Tensor, notes: list[str]) -> ModelOutputs:
        num_frames, height, width = images.shape[1], images.shape[3], images.shape[4]
        patch = self.model.patch_size
        tokens = num_frames * (math.ceil(height / patch) * math.ceil(width / patch) + 5)
        if tokens > self.options.max_tokens_all_to_all:
            raise UserError(
                f"{num_frames} frames at {width}x{height} make {tokens:,} tokens for global attention, "
                f"above the limit of {self.options.max_tokens_all_to_all:,}; use fewer frames "
                "(--max-frames), "
                "a smaller --max-pixels, or a model with the online backbone"
            )
        notes.append(f"all-to-all backbone: {num_frames} frames in one pass")
        with self._autocast():
            out = self.model.forward_all(images.to(self.device))
        g, s = out.geometry, out.segmentation
        intrinsics, _ = cameras_from_geometry(g.local_points[0], None, None)
        return ModelOutputs(
            points=g.points[0].float().cpu(),
            conf=g.conf[0].float().cpu(),
            camera_poses=g.camera_poses[0].float().cpu(),
            intrinsics=intrinsics.cpu(),
            class_logits=s.class_logits[0].float().cpu(),
            mask_logits=s.mask_logits[0].to(torch.float16).cpu(),
            query_embeddings=None if s.query_embeddings is None else s.query_embeddings[0].float().cpu(),
            logit_scale=self.model.logit_scale,
            depth=g.local_points[0, ..., 2].float().cpu(),
        )


def predict(model, images, options: PredictOptions | None = None, **kwargs) -> Prediction:
    """Images -> `Prediction` (labelled point cloud, cameras, label maps, query data).

    `model`: a `Pano3D`. images: a list of (H, W, 3) uint8 arrays, an (N, H, W, 3) uint8 array,
    file / folder / video paths, or `InputFrames`. Keyword arguments set `PredictOptions` fields
    (keyframes, render_chunk, resolution, device, precision, classes, ...); progress bars are off
    unless `options` or `progress=True` says otherwise. Also available as `pano3d.predict`.
    """
    options = replace(options or PredictOptions(progress=False), **kwargs)
    if isinstance(images, (str, Path)) or (
        isinstance(images, (list, tuple)) and images and isinstance(images[0], (str, Path))
    ):
        images = collect_inputs([images] if isinstance(images, (str, Path)) else list(images))
    elif not isinstance(images, InputFrames):
        images = list(np.asarray(images)) if isinstance(images, np.ndarray) else list(images)
    return refined(Predictor(model, options).predict(images), options, images)


def refined(prediction: Prediction, options: PredictOptions, frames=None) -> Prediction:
    """`prediction` refined on image matches when `options.refine` (`pano3d.refine`), else itself.
    frames: the decoded input it was predicted from (features are found at their full size)."""
    if not options.refine:
        return prediction
    images = frames.images if isinstance(frames, InputFrames) else frames
    originals = None if options.crop or images is None else [np.asarray(image) for image in images]
    return refine_prediction(prediction, options.refine_options, originals)[0]
