"""Evaluation of a dataset: scenes -> predictions (files or a model) -> protocol statistics -> report.

`evaluate_dataset(EvalRun(...))` is what `pano3d eval --data` and `pano3d demo` call. Predictions
come either from `<pred>/<scene>/predictions.npz` files or from `ModelPredictions`, which runs a
model on each scene's `color/` frames (one `Predictor` per run, no module-level cache; fp32 unless
its options say otherwise). `oracle` replaces predicted cameras / depth by GT before the lifting
(`pano3d.eval.oracle`). Every report carries a `run` entry: the machine's CPU and flags and, for a
model, its folder hash, the precision requested and the precision each prediction ran in, and
whether `--refine` was on (its options); a refined prediction's `RefineReport` (from the model run
or a `predict --refine` file) is kept per scene (`scenes[name]["refine"]`, summed in `refine`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pano3d.data.reader import SceneFiles
from pano3d.errors import UserError
from pano3d.eval import protocols as P
from pano3d.eval.dataset_io import (
    PREDICTION_FILE,
    list_scenes,
    prediction_from_arrays,
    read_prediction,
    read_scene,
)
from pano3d.eval.oracle import ORACLES, apply_oracle
from pano3d.eval.report import PROTOCOLS, build_report
from pano3d.eval.scene import FrameSelection, select_frames
from pano3d.inference.inputs import collect_inputs
from pano3d.inference.loading import load_model, predict_frames
from pano3d.inference.options import camera_source
from pano3d.inference.predictor import PredictOptions, Predictor, refined
from pano3d.model.fingerprint import model_folder_hash
from pano3d.prediction import Prediction
from pano3d.refine import RefineOptions, RefineReport
from pano3d.refine.matching import resolve_matcher
from pano3d.utils.machine import machine_info

EVAL_PRECISION = "fp32"  # evaluation's default: the same numbers on every machine


class ModelPredictions:
    """scene folder -> the arrays of its `predictions.npz`, predicted from its `color/` frames.

    `model`: a `Pano3D` or `PanSt3R`, or a model name / folder of either kind (loaded once, on
    first use; `pano3d.inference.loading`). With `options.refine` each prediction is refined
    (`pano3d.inference.predictor.refined`) before it is scored; a scene the refinement cannot take
    (the model sees no overlap) is scored unrefined, its report saying why.
    """

    def __init__(self, model, options: PredictOptions | None = None) -> None:
        self._model = model
        self._source = model if isinstance(model, (str, Path)) else None  # a name or folder: hashed
        self._options = options or PredictOptions(progress=False, precision=EVAL_PRECISION)
        self._predictor: Predictor | None = None
        self._precisions: list[str] = []  # the "precision NAME on DEVICE" note of each prediction
        self._cameras: str | None = None  # where the cameras came from, resolved by the first prediction

    def provenance(self) -> dict:
        """What ran: the model (name, folder hash), device, precision requested and used, resolution."""
        opts, source = self._options, self._source
        return {
            "model": str(source) if source is not None else type(self._model).__name__,
            "model_hash": model_folder_hash(source) if source is not None else None,
            "device": opts.device,
            "precision_requested": opts.precision,
            "precision_used": sorted(set(self._precisions)),
            "resolution": opts.resolution,
            "max_pixels": opts.max_pixels,
            "crop": opts.crop,
            "cameras": self._cameras or opts.cameras,
            "refine": asdict(opts.refine_options or RefineOptions()) if opts.refine else None,
        }

    def __call__(self, scene_dir: Path) -> dict[str, np.ndarray]:
        if isinstance(self._model, (str, Path)):
            self._model = load_model(self._model, self._options.device)
        if self._predictor is None:  # refined below, where a scene's refusal can be recorded
            self._predictor = Predictor(self._model, replace(self._options, refine=False))
            self._cameras = camera_source(self._options, self._predictor.runner)
        if not (Path(scene_dir) / "color").is_dir():
            raise UserError(f"{scene_dir}: no color/ folder with the frames to predict on")
        files = SceneFiles(scene_dir)  # the frames evaluation scores, in its order
        frames = collect_inputs([files.color_path(name) for name in files.frames])
        prediction = predict_frames(self._model, frames, self._options, self._predictor)
        prediction = self._refined(prediction, frames.images)
        # "precision fp32 on cpu" and the probe's choice without its timings ("precision auto -> ...")
        self._precisions += [n.split(":")[0] for n in prediction.notes if n.startswith("precision ")]
        return prediction.to_npz_arrays()

    def _refined(self, prediction: Prediction, images: list[np.ndarray]) -> Prediction:
        try:
            return refined(prediction, self._options, images)
        except UserError as exc:  # nothing to refine in this scene: scored unrefined, with the reason
            matcher = resolve_matcher((self._options.refine_options or RefineOptions()).matcher)
            report = RefineReport("kept", str(exc), matcher, frames=prediction.num_frames)
            notes = [*prediction.notes, report.summary()]
            return replace(prediction, notes=notes, refinement=report.to_dict())


def predict_for_eval(model, scene_dir, options: PredictOptions | None = None) -> dict[str, np.ndarray]:
    """Predict on the `color/` frames of a scene folder -> the arrays of a `predictions.npz`."""
    return ModelPredictions(model, options)(Path(scene_dir))


@dataclass
class EvalRun:
    """One evaluation: `data` (a GT scene folder or a folder of them) against either `pred`
    (a folder of `<scene>/predictions.npz`) or `predict` (scene folder -> npz arrays, e.g.
    `ModelPredictions`). `shard` = (index, count) keeps scenes index, index + count, ... of the
    sorted list. `frames` / `frame_count`: the frame subset scored (`select_frames`).
    `oracle`: None, or one of `ORACLES` (GT cameras / depth / both before the lifting).
    `require_cameras`: False lets a prediction without camera poses skip the camera protocol
    (`--protocol all` on files that have none); True makes that an error."""

    data: Path
    pred: Path | None = None
    predict: Callable[[Path], dict] | None = None
    protocols: tuple[str, ...] = PROTOCOLS
    classes: str | None = None
    frames: FrameSelection = "all"
    frame_count: int = 20
    shard: tuple[int, int] | None = None
    unite: P.UniteOptions = field(default_factory=P.UniteOptions)
    iggt: P.IggtOptions = field(default_factory=P.IggtOptions)
    pq: P.PqOptions = field(default_factory=P.PqOptions)
    oracle: str | None = None
    require_cameras: bool = False
    progress: bool = True

    def validate(self) -> None:
        if (self.pred is None) == (self.predict is None):
            raise UserError("evaluation needs exactly one of prediction files (--pred) or a model (--model)")
        if self.frame_count < 1:
            raise UserError("--frame-count must be >= 1")
        unknown = set(self.protocols) - set(PROTOCOLS)
        if unknown or not self.protocols:
            raise UserError(f"protocols must be among {PROTOCOLS}, got {self.protocols}")
        if self.oracle is not None and self.oracle not in ORACLES:
            raise UserError(f"--oracle must be one of {', '.join(ORACLES)}, got {self.oracle!r}")


def _scene_stats(run: EvalRun, gt, pred, frames) -> dict:
    keep = select_frames(len(frames), run.frames, run.frame_count)
    gt_sub, pred_sub = gt.subset(np.asarray(frames)[keep]), pred.subset(keep)
    if run.oracle is not None:
        try:
            pred_sub = apply_oracle(gt_sub, pred_sub, run.oracle)
        except ValueError as exc:
            raise UserError(f"scene {gt.name}, --oracle {run.oracle}: {exc}") from None
    stats = {}
    for protocol in run.protocols:
        if protocol == "cameras" and pred_sub.camera_poses is None and not run.require_cameras:
            continue
        try:
            if protocol == "unite":
                stats["unite"] = P.unite_scene(gt_sub, pred_sub, run.unite)
            elif protocol == "iggt":
                stats["iggt"] = P.iggt_scene(gt_sub, pred_sub, run.iggt)
            elif protocol == "cameras":
                stats["cameras"] = P.cameras_scene(gt_sub, pred_sub)
            else:
                stats["pq"] = P.pq_scene(gt_sub, pred_sub, run.pq)
        except ValueError as exc:
            raise UserError(f"scene {gt.name}, protocol {protocol}: {exc}") from None
    return stats


def evaluate_dataset(run: EvalRun) -> dict:
    """Score every scene of `run.data` with `run.protocols` -> the report (`pano3d.eval.report`)."""
    run.validate()
    scenes = list_scenes(run.data)
    if run.shard:
        scenes = scenes[run.shard[0] :: run.shard[1]]
    classes = None
    scene_stats: dict[str, dict] = {}
    refine: dict[str, dict] = {}
    for scene_dir in tqdm(scenes, desc="eval", unit="scene", disable=not run.progress, file=sys.stderr):
        gt = read_scene(scene_dir, run.classes)
        scene_classes = {
            "ids": list(gt.class_ids),
            "names": list(gt.class_names),
            "thing_ids": list(gt.thing_ids),
        }
        if classes is None:
            classes = scene_classes
        elif classes != scene_classes:
            raise UserError(f"scene {gt.name} uses other classes than the first scene; pass --classes")
        if run.predict is not None:
            pred, frames = prediction_from_arrays(run.predict(scene_dir), gt, f"model output for {gt.name}")
        else:
            pred, frames = read_prediction(run.pred / gt.name / PREDICTION_FILE, gt)
        scene_stats[gt.name] = _scene_stats(run, gt, pred, frames)
        if pred.refinement is not None:
            refine[gt.name] = pred.refinement
    options = {"frames": run.frames, "frame_count": run.frame_count, "oracle": run.oracle}
    options.update(unite=vars(run.unite), iggt=vars(run.iggt), pq=vars(run.pq))
    report = build_report(scene_stats, run.protocols, classes or {}, options, refine)
    report["run"] = run_provenance(run.predict)
    if run.shard:
        report["shard"] = {"index": run.shard[0], "count": run.shard[1]}
    return report


def run_provenance(predict) -> dict:
    """The `run` entry of a report: the machine (CPU model and SIMD flags, torch, threads) and, for
    a model (`ModelPredictions`), what ran (model folder hash, device, precision requested / used)."""
    info = machine_info()
    out = {key: info[key] for key in ("cpu_model", "cpu_flags", "cpu_kind", "torch", "torch_threads")}
    provenance = getattr(predict, "provenance", None)
    out["prediction"] = provenance() if callable(provenance) else "prediction files (--pred)"
    return out
