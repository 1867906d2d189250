"""The predict pipeline: frames -> any model kind -> `Prediction` (paper Sec. 4.1, Inference).

Hops (docs/architecture.md, "Data flow of predict"):
1. `runner_for(model, options)` (`inference.runners`): the model kind's runner;
2. frames resized to `runner.target_size` (`inference.resize.prepare_frames`);
3. the online loop (`backbones.online.loop.run_online_loop`): the keyframe pass
   (`runner.update`), then every frame rendered in chunks of `render_chunk` (`runner.render`);
4. every chunk through the one chunk post-processor (`inference.chunks.chunk_geometry`: cameras,
   reconciled points) into `SequenceAccumulator`;
5. the model kind's segmenter and the clean-up of non-finite / far points
   (`runner.sequence_prediction`: `inference.postprocess.build_prediction` for Pano3D, the official
   post-processing for PanSt3R) -> `Prediction`.

Online backbone: up to `keyframes` frames chosen by linspace fill the geometric memory and refine
the object queries (update phase); then every frame is rendered against that memory, each chunk
starting from the keyframe query state, so query k is the same instance in every frame. The class
of each query is read from the keyframe (update) pass, the same for every chunk. All-to-all: all
frames in one pass.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pano3d.backbones.online.loop import frame_chunks, run_online_loop
from pano3d.errors import UserError
from pano3d.inference.chunks import GeometryChunk, chunk_geometry, replaced_note
from pano3d.inference.inputs import InputFrames, collect_inputs
from pano3d.inference.match_cameras import with_match_cameras
from pano3d.inference.options import PredictOptions, camera_source, postprocess_for
from pano3d.inference.postprocess import ModelOutputs
from pano3d.inference.resize import prepare_frames
from pano3d.inference.runner import KeyState
from pano3d.inference.runners import runner_for
from pano3d.prediction import Prediction
from pano3d.refine import refine_prediction

__all__ = ["PredictOptions", "Predictor", "SequenceAccumulator", "predict"]


class SequenceAccumulator:
    """The chunks of a whole-sequence run, in memory, joined into `ModelOutputs` at the end."""

    def __init__(self, mask_dtype: torch.dtype) -> None:
        self.chunks: list[GeometryChunk] = []
        self.mask_dtype = mask_dtype

    def add(self, chunk: GeometryChunk) -> None:
        chunk.mask_logits = chunk.mask_logits.to(self.mask_dtype).cpu()
        self.chunks.append(chunk)

    @property
    def replaced(self) -> int:
        return sum(c.replaced for c in self.chunks)

    def outputs(self, state: KeyState) -> ModelOutputs:
        def joined(name: str) -> torch.Tensor:
            return torch.from_numpy(np.concatenate([getattr(c, name) for c in self.chunks]))

        arrays = state.query_arrays
        embeddings = arrays.get("query_embeddings")
        return ModelOutputs(
            points=joined("points"),
            conf=joined("confidence"),
            camera_poses=joined("camera_poses"),
            intrinsics=joined("intrinsics"),
            class_logits=state.class_logits,
            mask_logits=torch.cat([c.mask_logits for c in self.chunks], dim=1),
            query_embeddings=None if embeddings is None else torch.from_numpy(embeddings),
            logit_scale=arrays.get("logit_scale"),
            depth=joined("depth"),
        )


class Predictor:
    """Runs a model of any kind on decoded frames and post-processes the result into a `Prediction`.

    On CPU the model's linear layers run, for the duration of a prediction, on the kernel the
    precision probe measured fastest here (`pano3d.runtime.precision`: MKL, oneDNN or numpy's BLAS
    in float32; same parameters and outputs, plain `nn.Linear` again afterwards). Under bf16 their
    weights are prepacked in bf16 (10 % faster on the MUSt3R-size model at 26 frames: autocast
    would re-cast every weight for each render chunk).
    """

    def __init__(self, model, options: PredictOptions | None = None) -> None:
        self.options = options or PredictOptions()  # read only: never changed here
        self.options.validate()
        self.runner = runner_for(model, self.options)
        self.model = self.runner.model
        self.postprocess = postprocess_for(
            self.options, self.runner.recommended_min_confidence, self.runner.geometry_only
        )
        self.device = torch.device(self.options.device)

    @property
    def class_names(self) -> list[str]:
        return self.runner.class_names

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        return self.runner.target_size(height, width)

    def predict(self, frames: InputFrames | list[np.ndarray] | np.ndarray, names: list[str] | None = None):
        """frames: decoded input (any sizes) -> `Prediction` at the backbone's working resolution."""
        if isinstance(frames, InputFrames):
            images, names, notes = frames.images, frames.names, list(frames.notes)
        else:
            images, notes = list(frames), []
            names = names or [f"{i:06d}" for i in range(len(images))]
        if not images:
            raise UserError("no frames to predict on")
        runner = self.runner
        size = runner.target_size(*images[0].shape[:2])
        resized, _, resize_notes = prepare_frames(images, size, self.options.crop)
        notes += resize_notes
        if len(resized) == 1:
            notes.append("single view: the reconstruction is monocular (one pointmap, identity pose)")
        num_frames = len(resized)
        keyframes = runner.keyframes(num_frames)
        chunk = self.options.render_chunk if runner.streams else num_frames
        accumulator = SequenceAccumulator(runner.mask_dtype)
        with runner.running(size, min(num_frames, chunk)) as precision:
            notes += precision.notes
            notes.append(f"precision {precision.name} on {runner.device}")
            notes.append(runner.keyframe_note(len(keyframes), num_frames))
            chunks = frame_chunks(num_frames, chunk)
            state, rendered = run_online_loop(
                [keyframes],
                tqdm(
                    chunks, desc="render", unit="chunk", disable=not self.options.progress or len(chunks) < 2
                ),
                lambda batch, _: runner.update(resized[batch], batch),
                lambda frames, state: chunk_geometry(
                    runner.render(resized[frames.start : frames.stop], list(frames), state)
                ),
            )
            for part in rendered:
                accumulator.add(part)
        if accumulator.replaced:
            notes.append(replaced_note(accumulator.replaced))
        prediction = runner.sequence_prediction(
            accumulator.outputs(state), state, resized, list(names), notes, self.postprocess
        )
        if camera_source(self.options, runner) == "matches":
            prediction = with_match_cameras(prediction)
        return refined(prediction, self.options, images)


def predict(model, images, options: PredictOptions | None = None, **kwargs) -> Prediction:
    """Images -> `Prediction` (labelled point cloud, cameras, label maps, query data).

    `model`: a `Pano3D` or a converted `PanSt3R` (`pano3d.inference.loading.load_model`). images:
    a list of (H, W, 3) uint8 arrays, an (N, H, W, 3) uint8 array, file / folder / video paths, or
    `InputFrames`. Keyword arguments set `PredictOptions` fields (keyframes, render_chunk,
    resolution, device, precision, classes, ...); progress bars are off unless `options` or
    `progress=True` says otherwise. Also available as `pano3d.predict`.
    """
    options = replace(options or PredictOptions(progress=False), **kwargs)
    if isinstance(images, (str, Path)) or (
        isinstance(images, (list, tuple)) and images and isinstance(images[0], (str, Path))
    ):
        images = collect_inputs([images] if isinstance(images, (str, Path)) else list(images))
    elif not isinstance(images, InputFrames):
        images = list(np.asarray(images)) if isinstance(images, np.ndarray) else list(images)
    return Predictor(model, options).predict(images)


def refined(prediction: Prediction, options: PredictOptions, images: list[np.ndarray]) -> Prediction:
    """`prediction` refined on image matches when `options.refine` (`pano3d.refine`), else itself.
    images: the decoded input it was predicted from (features are found at their full size)."""
    if not options.refine:
        return prediction
    originals = None if options.crop else [np.asarray(image) for image in images]
    return refine_prediction(prediction, options.refine_options, originals)[0]
