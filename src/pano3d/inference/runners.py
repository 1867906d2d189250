"""The runners of Pano3D models, and `runner_for`: the one place the model kind is dispatched.

Kinds (`inference.runner` has the interface):
- `Pano3DOnline`: memory of the linspace keyframes (`Pano3D.update`), every chunk rendered against
  it (`Pano3D.render`, `inference.online`);
- `Pano3DAllToAll`: one `forward_all` pass over every frame (its "keyframes" are every frame; it
  does not stream);
- `PanSt3RRunner` (`inference.panst3r`): a converted PanSt3R in the official multi-view order.
"""

from __future__ import annotations

import numpy as np
import torch

from pano3d.backbones.online.keyframes import linspace_keyframes
from pano3d.classes import load_class_set
from pano3d.errors import UserError
from pano3d.inference.online import render_chunk, update_keyframes
from pano3d.inference.options import PredictOptions
from pano3d.inference.pano3d_stream import Pano3DStreamSegmenter
from pano3d.inference.panst3r import PanSt3RRunner
from pano3d.inference.postprocess import ModelOutputs, PostprocessConfig, build_prediction
from pano3d.inference.resize import all_to_all_target_size, online_target_size
from pano3d.inference.runner import KeyState, RawChunk, Runner, frames_tensor
from pano3d.model import Pano3D
from pano3d.panst3r.model import PanSt3R
from pano3d.prediction import Prediction
from pano3d.text.cache import embed_texts


class _Pano3DRunner(Runner):
    def __init__(self, model: Pano3D, options: PredictOptions) -> None:
        super().__init__(model, options)
        self.model.to(self.device)
        self.class_names = list(model.class_names)
        self.is_thing = np.asarray(model.thing_classes, bool)
        head = model.config.head
        self.recommended_min_confidence = model.config.min_confidence
        self.recommended_cameras = model.config.cameras
        self.geometry_only = bool(getattr(model, "geometry_only", False))
        if self.geometry_only and options.classes:
            raise UserError(
                "this model holds only a backbone: it predicts geometry only (no trained segmentation head), "
                "so its classes cannot be swapped (--classes cannot apply); train a Pano3D model from it "
                "(docs/training.md)"
            )
        if options.classes:
            self._swap_classes(options.classes)
        self.text_encoder = head.text_encoder or ""
        self.text_template = getattr(head, "text_template", "{}") or "{}"

    def _swap_classes(self, spec: str) -> None:
        class_set = load_class_set(spec)
        encoder = self.model.config.head.text_encoder
        if not encoder:
            raise UserError("this model does not record its text encoder, so its classes cannot be swapped")
        embeddings = embed_texts(list(class_set.names), encoder, self.model.config.head.text_template)
        self.model.set_class_embeddings(embeddings, list(class_set.names), thing_classes=class_set.thing_mask)
        self.class_names = list(class_set.names)
        self.is_thing = np.asarray(class_set.thing_mask, bool)

    @property
    def patch_size(self) -> int:
        return self.model.patch_size

    def sequence_prediction(
        self, outputs: ModelOutputs, state: KeyState, images: np.ndarray, names: list[str],
        notes: list[str], config: PostprocessConfig,
    ) -> Prediction:  # fmt: skip
        """The whole sequence's `Prediction`: Mask2Former's inference and the clean-up
        (`inference.postprocess.build_prediction`)."""
        prediction = build_prediction(outputs, images, names, self.class_names, self.is_thing, config, notes)
        prediction.text_encoder, prediction.text_template = self.text_encoder, self.text_template
        return prediction

    def stream_segmenter(self, state: KeyState, size: tuple[int, int], config: PostprocessConfig):
        return Pano3DStreamSegmenter(state.class_logits, self.class_names, self.is_thing, config)

    def _query_arrays(self, class_logits: torch.Tensor, embeddings: torch.Tensor | None) -> dict:
        arrays = {"query_class_logits": class_logits.cpu().float().numpy()}
        if embeddings is not None and self.model.logit_scale is not None:
            arrays["query_embeddings"] = embeddings.cpu().float().numpy()
            arrays["logit_scale"] = float(self.model.logit_scale)
        return arrays


class Pano3DOnline(_Pano3DRunner):
    """`Pano3D` with the online backbone: `Pano3D.update` of the linspace keyframes, then
    `Pano3D.render` of any chunk against that memory (`inference.online`)."""

    kind = "pano3d-online"

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        resolution = self.options.resolution or self.model.default_resolution
        return online_target_size(height, width, resolution, self.patch_size, self.options.crop)

    def keyframes(self, num_frames: int) -> list[int]:
        return linspace_keyframes(num_frames, self.options.keyframes)

    def keyframe_note(self, num_keyframes: int, num_frames: int) -> str:
        return f"online backbone: {num_keyframes} keyframes (linspace) of {num_frames} frames"

    def update(self, images: np.ndarray, keyframes: list[int]) -> KeyState:
        state = update_keyframes(self.model, frames_tensor(images, self.device), self.precision.autocast)
        arrays = self._query_arrays(state.class_logits, state.query_embeddings)
        return KeyState(keyframes, state.class_logits.cpu(), arrays, inner=state)

    def render(self, images: np.ndarray, frames: list[int], state: KeyState) -> RawChunk:
        out = render_chunk(
            self.model, frames_tensor(images, self.device), state.inner, self.precision.autocast
        )
        return RawChunk(out.points, out.local_points, out.conf, out.mask_logits)


class Pano3DAllToAll(_Pano3DRunner):
    """`Pano3D` with the all-to-all backbone: one `forward_all` pass over every frame (the
    "keyframe pass"); `render` hands out its frames. Global attention: it does not stream."""

    kind = "pano3d-all-to-all"
    streams = False

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        return all_to_all_target_size(height, width, self.options.max_pixels, self.patch_size)

    def keyframes(self, num_frames: int) -> list[int]:
        return list(range(num_frames))

    def keyframe_note(self, num_keyframes: int, num_frames: int) -> str:
        return f"all-to-all backbone: {num_frames} frames in one pass"

    def check_tokens(self, num_frames: int, size: tuple[int, int]) -> None:
        height, width = size
        patch = self.patch_size
        tokens = num_frames * (-(-height // patch) * -(-width // patch) + 5)
        if tokens > self.options.max_tokens_all_to_all:
            raise UserError(
                f"{num_frames} frames at {width}x{height} make {tokens:,} tokens for global attention, "
                f"above the limit of {self.options.max_tokens_all_to_all:,}; use fewer frames "
                "(--max-frames), a smaller --max-pixels, or a model with the online backbone"
            )

    def update(self, images: np.ndarray, keyframes: list[int]) -> KeyState:
        self.check_tokens(len(images), images.shape[1:3])
        with self.precision.autocast():
            out = self.model.forward_all(frames_tensor(images, self.device))
        s = out.segmentation
        class_logits = s.class_logits[0].float().cpu()
        embeddings = None if s.query_embeddings is None else s.query_embeddings[0].float()
        arrays = self._query_arrays(class_logits, embeddings)
        return KeyState(keyframes, class_logits, arrays, inner=out)

    def render(self, images: np.ndarray, frames: list[int], state: KeyState) -> RawChunk:
        g, s = state.inner.geometry, state.inner.segmentation
        index = torch.as_tensor(frames)
        return RawChunk(
            g.points[0, index].float(),
            g.local_points[0, index].float(),
            g.conf[0, index].float(),
            s.mask_logits[0][:, index],
            poses=g.camera_poses[0, index].float(),
        )


def runner_for(model, options: PredictOptions) -> Runner:
    """The runner of `model`'s kind: the one dispatch on the model kind."""
    if isinstance(model, PanSt3R):
        return PanSt3RRunner(model, options)
    if model.config.backbone == "online":
        return Pano3DOnline(model, options)
    return Pano3DAllToAll(model, options)
