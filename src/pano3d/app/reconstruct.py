"""One run of `pano3d app`: uploads -> frames -> `Prediction` -> the output folder of `pano3d predict`.

The steps are the library calls of `pano3d predict`: `collect_inputs` decodes the staged uploads,
`load_model` + `predict_frames` predict (any model folder, PanSt3R included), and `pano3d.save`
writes result/ (viewer.html, point cloud, label maps, overlays, COLMAP, GLB).
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pano3d
from pano3d.app.config import AppConfig
from pano3d.app.models import ModelCache
from pano3d.app.sessions import Session
from pano3d.app.uploads import stage_uploads, user_message
from pano3d.errors import UserError
from pano3d.export.writer import ExportOptions
from pano3d.inference.inputs import collect_inputs
from pano3d.inference.loading import predict_frames
from pano3d.inference.predictor import PredictOptions

Report = Callable[[float, str], None]
PRECISIONS = ("auto", "fp32", "bf16", "int8")
MAX_CLASS_NAME = 200


@dataclass
class RunSettings:
    """What the page asked for. classes: a class set name (None = the model's own); custom_classes:
    free-text class names, separated by commas or new lines (they win over `classes`);
    resolution: the model input side (None = the model's own); every / max_frames: video sampling."""

    model: str
    precision: str = "auto"
    keyframes: int = 20
    resolution: int | None = None
    every: int = 1
    max_frames: int | None = None
    classes: str | None = None
    custom_classes: str = ""


@dataclass
class RunResult:
    """A finished run: frames (N), frame size (W, H), points in the cloud, segments, seconds per step."""

    frames: int
    size: tuple[int, int]
    points: int
    segments: int
    instances: int
    seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        steps = ", ".join(f"{name} {s:.1f} s" for name, s in self.seconds.items())
        return (
            f"{self.frames} frames at {self.size[0]}x{self.size[1]}, {self.points:,} points, "
            f"{self.segments} segments ({self.instances} instances); {sum(self.seconds.values()):.1f} s "
            f"({steps})"
        )


def parse_class_names(text: str, limit: int) -> list[str]:
    """'chair, rice cooker\\nlamp' -> ['chair', 'rice cooker', 'lamp'] (repeats dropped)."""
    names = list(dict.fromkeys(n.strip() for n in re.split(r"[,\n]", text) if n.strip()))
    if len(names) > limit:
        raise UserError(f"{len(names)} class names given; at most {limit}")
    long = [n for n in names if len(n) > MAX_CLASS_NAME]
    if long:
        raise UserError(f"class name {long[0][:40]!r}... is longer than {MAX_CLASS_NAME} characters")
    return names


def class_spec(settings: RunSettings, session: Session, limit: int) -> str | None:
    """The `PredictOptions.classes` of a run: a class set name, a class file written into the
    session folder for free-text classes, or None (the model's own classes)."""
    names = parse_class_names(settings.custom_classes or "", limit)
    if names:
        path = session.folder / "classes.txt"
        path.write_text("\n".join(names) + "\n", encoding="utf-8")
        return str(path)
    return settings.classes or None


def check_settings(settings: RunSettings, config: AppConfig, allowed_models: set[str]) -> None:
    if settings.model not in allowed_models:  # the page offers only these; never a path from a client
        raise UserError(f"model {settings.model!r} is not offered by this server")
    if settings.precision not in PRECISIONS:
        raise UserError(f"precision must be one of {', '.join(PRECISIONS)}, got {settings.precision!r}")
    if settings.max_frames is not None and not 1 <= settings.max_frames <= config.max_frames:
        raise UserError(f"max frames must be between 1 and {config.max_frames}, got {settings.max_frames}")


def reconstruct(
    session: Session,
    files: list[tuple[Path, str]],
    settings: RunSettings,
    config: AppConfig,
    models: ModelCache,
    allowed_models: set[str],
    report: Report,
) -> RunResult:
    """Run the whole pipeline on `files` ((path, name the user gave) pairs) into session.result_dir."""
    check_settings(settings, config, allowed_models)
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    report(0.0, "checking the uploads")
    staged = stage_uploads(files, session.inputs_dir, config)
    report(0.05, f"decoding {len(staged)} file(s)")
    try:
        frames = collect_inputs(
            staged, every=settings.every, max_frames=settings.max_frames or config.default_max_frames
        )
    except UserError as exc:
        raise UserError(user_message(exc, staged)) from None
    seconds["decode"] = time.perf_counter() - start
    report(0.15, f"loading the model {settings.model}")
    mark = time.perf_counter()
    model = models.get(settings.model, config.device)
    options = PredictOptions(
        keyframes=settings.keyframes,
        resolution=settings.resolution,
        device=config.device,
        precision=settings.precision,  # type: ignore[arg-type]
        classes=class_spec(settings, session, config.max_classes),
        progress=True,
    )
    options.validate()
    report(0.2, f"predicting {len(frames)} frames")
    prediction = predict_frames(model, frames, options)
    kept = int(prediction.kept().sum())  # the one kept-point rule of the exports
    if kept == 0:  # the app has no confidence setting: say what to try instead
        raise UserError(
            f"the model is confident about no point of these {len(frames)} frames (threshold "
            f"{prediction.min_confidence:g}); try more overlapping photos or another model"
        )
    seconds["predict"] = time.perf_counter() - mark
    report(0.85, "writing the outputs")
    mark = time.perf_counter()
    session.zip_path.unlink(missing_ok=True)
    pano3d.save(prediction, session.result_dir, ExportOptions(overwrite=True, title="pano3d app"))
    session.queries = []
    session.version += 1
    seconds["export"] = time.perf_counter() - mark
    report(1.0, "done")
    return RunResult(
        frames=prediction.num_frames,
        size=(prediction.images.shape[2], prediction.images.shape[1]),
        points=kept,
        segments=len(prediction.segments),
        instances=sum(1 for s in prediction.segments if s.is_thing),
        seconds=seconds,
        notes=list(frames.notes) + [n for n in prediction.notes if n not in frames.notes],
    )
