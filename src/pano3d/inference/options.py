"""The options of a run: `PredictOptions` (every prediction) and `StreamOptions` (`--stream`,
which holds a `PredictOptions` rather than copies of its fields)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

from pano3d.errors import UserError
from pano3d.inference.postprocess import PostprocessConfig
from pano3d.model.config import CAMERA_SOURCES
from pano3d.prediction import resolve_min_confidence
from pano3d.refine import RefineOptions

Precision = Literal["auto", "fp32", "bf16", "int8"]
CameraChoice = Literal["auto", "pointmaps", "matches"]
CAMERA_CHOICES = ("auto", *CAMERA_SOURCES)  # --cameras; "auto" = the model folder's


@dataclass
class PredictOptions:
    """keyframes: memory frames of the online backbone (linspace; paper: up to 20).
    render_chunk: frames rendered per call (bounds activation memory, not the result).
    resolution: online backbone input side (224, 512 family, or any multiple of the patch size);
      None = the resolution the model was trained at.
    max_pixels: all-to-all pixel budget per frame (Pi3's loader uses 255,000).
    max_tokens_all_to_all: refuse all-to-all requests above this many tokens (global attention).
    precision: "auto" = fp32 on the fastest output-preserving fp32 kernel of this machine, measured
      once per model and resolution bucket (`pano3d.runtime.precision`); "bf16" / "int8" (dynamic
      int8 linears, CPU) change outputs slightly and are opt-in.
    classes: a class set name or file replacing the model's classes (open vocabulary), or None.
    crop: centre-crop frames (online: to R x R) instead of resizing them whole (`inference.resize`).
    cameras: "pointmaps" (each view's global pointmap fitted to its local one, the paper),
      "matches" (solved from image matches on the per-view depth, `pano3d.inference.match_cameras`)
      or "auto" (what the model folder recommends, `Pano3DConfig.cameras`; else "pointmaps").
      In `--stream`: the keyframes' cameras, every frame moved by its nearest keyframe's
      correction (`pano3d.inference.stream_refine.match_stream`).
    refine: bundle-adjust the cameras on image matches and re-lift the dense result on them
      (`pano3d.refine`, docs/refine.md; after `cameras`); refine_options: how (None = `RefineOptions()`).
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
    cameras: CameraChoice = "auto"
    refine: bool = False
    refine_options: RefineOptions | None = None

    def validate(self) -> None:
        if self.keyframes < 1:
            raise UserError(f"--keyframes must be >= 1, got {self.keyframes}")
        if self.render_chunk < 1:
            raise UserError(f"--render-chunk must be >= 1, got {self.render_chunk}")
        if self.resolution is not None and not 16 <= self.resolution <= 4096:
            raise UserError(f"--resolution must be between 16 and 4096 pixels, got {self.resolution}")
        if self.cameras not in CAMERA_CHOICES:
            raise UserError(f"--cameras must be one of {', '.join(CAMERA_CHOICES)}, got {self.cameras!r}")
        if not 14 * 14 <= self.max_pixels <= 50_000_000:
            raise UserError(f"--max-pixels must be between 196 and 50,000,000, got {self.max_pixels}")


def postprocess_for(
    options: PredictOptions, recommended: float | None, geometry_only: bool = False
) -> PostprocessConfig:
    """The post-processing of a run, resolved once: `options.postprocess` with its confidence
    threshold resolved against the model's recommendation (`resolve_min_confidence`; the value is
    stored on the prediction / in the stream's meta.json) and tiles on `options.device`.
    geometry_only: the model has no trained segmentation head (a backbone-only folder), so no query
    is kept (no segments, every pixel unlabelled)."""
    threshold = resolve_min_confidence(options.postprocess.min_confidence, recommended)
    config = replace(options.postprocess, min_confidence=threshold, device=options.device)
    return replace(config, object_threshold=1.0) if geometry_only else config


def camera_source(options: PredictOptions, runner) -> str:
    """Where a run's cameras come from: `options.cameras`, "auto" resolved by the model folder's
    recommendation (`runner.recommended_cameras`)."""
    return runner.recommended_cameras if options.cameras == "auto" else options.cameras


@dataclass
class StreamOptions:
    """`predict --stream`: the run's `PredictOptions` (composed, not copied: keyframes,
    render_chunk, resolution, precision, device, crop, post-processing), plus what the stream
    writes. write_npz: OUT/frames/<name>.npz; compress_npz: zip them; max_sample_frames: evenly
    spaced frames in predictions.npz and the viewer / GLB / COLMAP exports (bounds their memory);
    frame_point_budget: at most this many points of each frame in OUT/points.ply (seeded, evenly
    random; None: all kept points; the frame files always hold every pixel); on_chunk: called with
    (frames done, RSS MiB) after every chunk; overwrite: as `ExportOptions.overwrite`."""

    predict: PredictOptions = field(default_factory=lambda: PredictOptions(progress=False))
    write_npz: bool = True
    compress_npz: bool = False
    max_sample_frames: int = 16
    frame_point_budget: int | None = None
    on_chunk: Callable[[int, float], None] | None = None
    overwrite: bool = False  # replace an earlier output even if it holds files pano3d did not write

    def validate(self) -> None:
        self.predict.validate()
        if self.max_sample_frames < 1:
            raise UserError(f"max_sample_frames must be >= 1, got {self.max_sample_frames}")
        if self.frame_point_budget is not None and self.frame_point_budget < 1:
            raise UserError(f"--frame-points must be >= 1, got {self.frame_point_budget}")
