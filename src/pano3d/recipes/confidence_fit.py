"""Phase D of recipe v2: fit a model's confidence channel to the errors of its own exported points.

    record = fit_confidence(model_dir, data_dir, scenes=64, out=out_dir)   # training/fit_confidence.py

Why: trained with MUSt3R's loss, the small model's confidence ends at its floor C = 1 everywhere
(its errors stay far above alpha), and re-training the channel with a median-relative alpha moved
it off the floor without ranking points (docs/results.md, "Confidence"). The error a user filters
by is not the loss's: it is the distance of an exported point from the truth after the scene's
Sim(3) alignment, relative to the GT depth, and the ranking that matters is the AUROC of the IGGT
report. Both are taken from `pano3d.eval` itself: the prediction of a scene folder is
`eval.run.ModelPredictions` (what `pano3d eval --model` runs), the error is
`eval.protocols.aligned_points` + `relative_point_errors`, and every AUROC is
`eval.confidence.confidence_ranking` averaged over scenes as `aggregate_confidence` does.

What: the model predicts on training scenes (folders in the eval format, e.g. the training pool;
never the held-out ones) in fp32. A hook records every call of the online backbone's pointmap
head: the decoder tokens it reads (T, D) and its raw output. Each view's exported confidence
equals the confidence of one of those calls; that call's tokens are the view's features. Per
scene the target is log(error) minus the scene's median log error; a ridge regression from tokens
to the p*p targets of each token's patch (`pano3d.backbones.online.pointmap_head`'s pixel order) is
solved in closed form, its strength chosen on the last quarter of the scenes, then refit on all of
them. The head's confidence rows become minus that regression: C = 1 + e^(-predicted log error),
about 2 at the scene's median error and larger for points predicted better. Nothing else in the
model changes (checked before the folder is written).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from pano3d.backbones.online.pointmap_head import LinearPointmapHead, postprocess_raw
from pano3d.errors import UserError
from pano3d.eval import protocols as P
from pano3d.eval.confidence import aggregate_confidence, confidence_ranking
from pano3d.eval.dataset_io import list_scenes, prediction_from_arrays, read_scene
from pano3d.eval.run import ModelPredictions
from pano3d.inference.predictor import PredictOptions
from pano3d.model import Pano3D, read_provenance
from pano3d.utils.provenance import repo_relative

RIDGE_GRID = (0.1, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5)
MIN_ERROR = 1e-4  # relative error floor before the log


def pointmap_head(model: Pano3D) -> LinearPointmapHead:
    heads = [m for m in model.modules() if isinstance(m, LinearPointmapHead)]
    if len(heads) != 1:
        raise UserError(f"expected one online pointmap head, found {len(heads)} (an all-to-all model?)")
    return heads[0]


@contextmanager
def recorded_head_calls(head: LinearPointmapHead) -> Iterator[list[tuple[torch.Tensor, torch.Tensor]]]:
    """Yields a list that fills with (tokens (V, T, D), raw (V, H, W, 7)) per head call."""
    calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def hook(module, args, raw):
        tokens = args[0].detach().float()
        views = raw.reshape(-1, *raw.shape[-3:])
        calls.append(
            (tokens.reshape(len(views), -1, tokens.shape[-1]).clone(), views.detach().float().clone())
        )

    handle = head.register_forward_hook(hook)
    try:
        yield calls
    finally:
        handle.remove()


def to_patches(image: np.ndarray, p: int) -> np.ndarray:
    """(H, W) -> (T, p*p): row = token (py, px) in raster order, column dy*p + dx."""
    H, W = image.shape
    return image.reshape(H // p, p, W // p, p).transpose(0, 2, 1, 3).reshape(-1, p * p)


def scene_point_errors(scene_dir: Path, predict: Callable[[Path], dict]):
    """(errors (N, h, w), confidence (N, h, w)) of the scene's exported points, as the IGGT report
    ranks them: `predict` (e.g. `ModelPredictions`) -> Sim(3)-aligned points -> relative errors."""
    gt = read_scene(scene_dir)
    pred, frames = prediction_from_arrays(predict(scene_dir), gt, f"model output for {gt.name}")
    gt = gt.subset(np.asarray(frames))
    points, _ = P.aligned_points(gt, pred, P.IggtOptions())
    return P.relative_point_errors(gt, points), np.asarray(pred.confidence, np.float32)


def scene_samples(predict: Callable[[Path], dict], head: LinearPointmapHead, scene_dir: Path):
    """-> tokens (V*T, D), errors (V*T, p*p) (NaN without GT), confidence (V*T, p*p)."""
    with recorded_head_calls(head) as calls:
        errors, confidence = scene_point_errors(scene_dir, predict)
    all_tokens = torch.cat([t for t, _ in calls])
    all_conf = postprocess_raw(torch.cat([r for _, r in calls]))["conf"].numpy()
    if all_conf.shape[1:] != confidence.shape[1:]:
        raise UserError(f"{scene_dir}: head output {all_conf.shape[1:]} vs exported {confidence.shape[1:]}")
    tokens, errs, confs = [], [], []
    for view in range(len(confidence)):
        gap = np.abs(all_conf - confidence[view]).reshape(len(all_conf), -1).max(axis=1)
        call = int(gap.argmin())
        if gap[call] > 1e-4 * float(np.abs(confidence[view]).max()):
            raise UserError(f"{scene_dir}: view {view}'s confidence matches no head call")
        tokens.append(all_tokens[call].numpy())
        errs.append(to_patches(errors[view], head.patch_size))
        confs.append(to_patches(confidence[view], head.patch_size))
    return np.concatenate(tokens), np.concatenate(errs), np.concatenate(confs)


def targets(errors: np.ndarray, scene: np.ndarray) -> np.ndarray:
    """log(error) minus each scene's median log error; 0 where there is no GT."""
    y = np.log(np.clip(errors, MIN_ERROR, None))
    for s in np.unique(scene):
        rows = scene == s
        y[rows] -= np.nanmedian(y[rows])
    return np.where(np.isfinite(y), y, 0.0)


def solve_ridge(tokens: np.ndarray, y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """tokens (M, D), y (M, K) -> weight (D, K), bias (K,) of y ~ tokens @ weight + bias (bias free)."""
    x = np.concatenate([tokens, np.ones((len(tokens), 1))], axis=1).astype(np.float64)
    penalty = ridge * np.eye(x.shape[1])
    penalty[-1, -1] = 0.0
    solution = np.linalg.solve(x.T @ x + penalty, x.T @ y)
    return solution[:-1], solution[-1]


def mean_auroc(score: np.ndarray, errors: np.ndarray, scene: np.ndarray) -> float:
    """The IGGT report's AUROC of `score` (per scene `confidence_ranking`, averaged as
    `aggregate_confidence`); NaN when no scene has enough points."""
    stats = [confidence_ranking(errors[scene == s], score[scene == s]) for s in np.unique(scene)]
    return float(aggregate_confidence(stats).get("auroc", float("nan")))


def fit(tokens: np.ndarray, errors: np.ndarray, scene: np.ndarray, grid=RIDGE_GRID) -> dict:
    """Ridge strength chosen on the last quarter of the scenes, then refit on all."""
    scenes = np.unique(scene)
    if len(scenes) < 2:
        raise UserError("fitting needs at least 2 scenes (one to choose the ridge strength)")
    held = np.isin(scene, scenes[-max(1, len(scenes) // 4) :])
    y = targets(errors, scene)
    scores = {}
    for ridge in grid:
        weight, bias = solve_ridge(tokens[~held], y[~held], ridge)
        scores[ridge] = mean_auroc(-(tokens[held] @ weight + bias), errors[held], scene[held])
    best = max(grid, key=lambda ridge: np.nan_to_num(scores[ridge], nan=-np.inf))
    weight, bias = solve_ridge(tokens, y, best)
    return {"weight": weight, "bias": bias, "ridge": best, "validation_auroc": scores}


def check_only_confidence_rows_changed(model: Pano3D, head: LinearPointmapHead, before: dict) -> None:
    prefix = next(name for name, module in model.named_modules() if module is head) + ".proj."
    rows = head.confidence_rows
    for key, value in model.state_dict().items():
        old = before[key]
        if key.startswith(prefix):
            value, old = (
                torch.cat([value[: rows.start], value[rows.stop :]]),
                torch.cat([old[: rows.start], old[rows.stop :]]),
            )
        if not torch.equal(value, old):
            raise RuntimeError(f"the fit changed {key}, not only the confidence rows")


def fit_confidence(
    model_dir: str | Path, data: str | Path, scenes: int, out: str | Path, log: Callable[[str], None] = print
) -> dict:
    """Phase D on the first `scenes` scene folders of `data`; writes the refit model to `out` (its
    provenance gains a "confidence_fit" record, paths relative to the repository) and returns it."""
    torch.manual_seed(0)
    model = Pano3D.from_pretrained(model_dir)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    head = pointmap_head(model)
    predict = ModelPredictions(model, PredictOptions(precision="fp32", progress=False))
    samples = []
    for index, scene_dir in enumerate(list_scenes(Path(data))[:scenes]):
        tokens, errors, confidence = scene_samples(predict, head, scene_dir)
        samples.append((tokens, errors, confidence, np.full(len(tokens), index)))
        log(f"{scene_dir.name}: {len(tokens)} tokens, median error {np.nanmedian(errors):.3f}")
    tokens, errors, confidence, scene = (np.concatenate(parts) for parts in zip(*samples))
    result = fit(tokens, errors, scene)
    head.set_confidence_rows(
        torch.from_numpy(-result["weight"].T).float(), torch.from_numpy(-result["bias"]).float()
    )
    check_only_confidence_rows_changed(model, head, before)
    fitted = 1.0 + np.exp(-(tokens @ result["weight"] + result["bias"]))
    record = {
        "data": repo_relative(data),
        "scenes": len(samples),
        "ridge": result["ridge"],
        "validation_auroc": {str(k): round(v, 4) for k, v in result["validation_auroc"].items()},
        "fit_scenes_auroc_before": round(mean_auroc(confidence, errors, scene), 4),
        "fit_scenes_auroc_after": round(mean_auroc(fitted, errors, scene), 4),
    }
    provenance = read_provenance(model_dir)
    provenance["confidence_fit"] = record
    model.save_pretrained(out, provenance=provenance)
    return record
