"""The runner interface that every model kind implements (`inference.runners` lists the kinds).

    runner = runner_for(model, options)            # `inference.runners`: the one dispatch on the kind
    size = runner.target_size(height, width)       # frames are resized to this (`inference.resize`)
    keys = runner.keyframes(num_frames)            # frame numbers of the keyframe pass
    with runner.running(size, batch):              # precision (measured or requested) applied
        state = runner.update(keyframe_images, keys)   # (k, H, W, 3) uint8 -> `KeyState`
        chunk = runner.render(images, frames, state)   # (n, H, W, 3) uint8 -> `RawChunk`

What happens to a chunk afterwards is the same for every kind (`inference.chunks`); the kind's own
segmenter turns the masks into labels (`Runner.sequence_prediction` for a whole sequence,
`Runner.stream_segmenter` for a stream).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch

from pano3d.inference.options import PredictOptions
from pano3d.runtime.precision import Precision, resolve_precision
from pano3d.runtime.workload import model_workload


def resolve_run_precision(
    model, requested: str, device: torch.device, grid: tuple[int, int], batch: int
) -> Precision:
    """`resolve_precision` for a run of `model` on frames of `grid` patches, `batch` per call."""
    return resolve_precision(requested, device, model=model, workload=model_workload(model, grid, batch))


@dataclass
class RawChunk:
    """n rendered frames, float32: points / local_points (n, H, W, 3) and conf (n, H, W) on the
    model's device; mask_logits (K, n, h, w) on the CPU (float16 for Pano3D, float32 for PanSt3R);
    poses (n, 4, 4) camera-to-world when the model predicts them (all-to-all), else None (from
    the pointmaps, `inference.chunks`); reconcile: put world points that disagree with their own
    depth at that depth (Pano3D; PanSt3R keeps the official world pointmaps, for parity)."""

    points: torch.Tensor
    local_points: torch.Tensor
    conf: torch.Tensor
    mask_logits: torch.Tensor
    poses: torch.Tensor | None = None
    reconcile: bool = True


@dataclass
class KeyState:
    """After the keyframe pass: keyframes (frame numbers), class_logits (K, C + 1) float32 on the
    CPU (last column: no object), query arrays for `Prediction` (query_embeddings, logit_scale,
    query_class_logits; PanSt3R also query_scores) and what the runner renders from (`inner`)."""

    keyframes: list[int] | None
    class_logits: torch.Tensor
    query_arrays: dict
    inner: object = None
    cached: dict = field(default_factory=dict)  # PanSt3R: frame number -> (raw, native masks)


def frames_tensor(images: np.ndarray, device: torch.device) -> torch.Tensor:
    """(n, H, W, 3) uint8 -> (1, n, 3, H, W) float32 in [0, 1] on `device`."""
    return (
        torch.from_numpy(np.ascontiguousarray(images))
        .permute(0, 3, 1, 2)
        .float()
        .div_(255.0)[None]
        .to(device)
    )


class Runner:
    """What every kind provides (module doc)."""

    kind = ""
    streams = True
    mask_dtype = torch.float16  # how mask logits are kept (prediction, frame files)

    def __init__(self, model, options: PredictOptions) -> None:
        self.model = model.eval()
        self.options = options
        self.device = torch.device(options.device)
        self._precision: Precision | None = None

    # what the prediction records
    class_names: list[str]
    is_thing: np.ndarray
    text_encoder: str = ""
    text_template: str = "{}"
    recommended_min_confidence: float | None = None
    recommended_cameras: str = "pointmaps"  # `Pano3DConfig.cameras` of the model folder
    geometry_only: bool = False  # a backbone-only folder: no trained segmentation head, no segments

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        raise NotImplementedError

    def keyframes(self, num_frames: int) -> list[int]:
        raise NotImplementedError

    def requested_precision(self) -> str:
        return self.options.precision

    @property
    def precision(self) -> Precision:
        if self._precision is None:
            raise RuntimeError("use the runner inside `with runner.running(size, batch)`")
        return self._precision

    @contextlib.contextmanager
    def running(self, size: tuple[int, int], batch: int) -> Iterator[Precision]:
        """The run's precision for frames of `size`, `batch` per call, applied to the model."""
        patch = self.patch_size
        grid = (size[0] // patch, size[1] // patch)
        self._precision = resolve_run_precision(
            self.model, self.requested_precision(), self.device, grid, batch
        )
        try:
            with self._precision.applied(self.model), torch.inference_mode():
                yield self._precision
        finally:
            self._precision = None

    @property
    def patch_size(self) -> int:
        raise NotImplementedError

    def update(self, images: np.ndarray, keyframes: list[int]) -> KeyState:
        raise NotImplementedError

    def render(self, images: np.ndarray, frames: list[int], state: KeyState) -> RawChunk:
        raise NotImplementedError

    def keyframe_note(self, num_keyframes: int, num_frames: int) -> str:
        raise NotImplementedError

    def sequence_prediction(
        self, outputs, state: KeyState, images: np.ndarray, names: list[str], notes, config
    ):
        """A whole sequence's `ModelOutputs` -> `Prediction` (the kind's segmenter + clean-up)."""
        raise NotImplementedError

    def stream_segmenter(self, state: KeyState, size: tuple[int, int], config):
        """The kind's segmenter of a stream: chunk / end_stream / needs_pass / observe / end_pass /
        labels / instances (`inference.pano3d_stream`, `inference.panst3r_stream`)."""
        raise NotImplementedError
