"""Readers for the official ScanNet benchmark file formats and the drop-in evaluations built on them.

Formats (same as `BenchmarkScripts/3d_evaluation`):
* GT instance file `<gt>/<scene>.txt`: one integer per mesh vertex, `nyu40_label * 1000 + instance`, 0 = none.
* GT semantic file `<gt>/<scene>.txt`: one NYU40 id per vertex.
* Prediction root `<pred>/`: every `*.txt` directly inside it is one scene (the official scripts skip
  their own output names `semantic_instance_evaluation.txt` / `semantic_label_evaluation.txt`).
  - instance: lines `<relative mask path> <label id> <confidence>` separated by single spaces; the mask
    path is relative to the prediction file and must stay inside the prediction root; each mask file holds
    one integer per vertex (non-zero = inside). A mask path listed twice keeps its first position and
    the last line's label and confidence (the official reader stores lines in a dict keyed by path).
  - semantic: one predicted id per vertex.
Results are dicts in the schema of the golden fixtures' `expected.json` (NaN written as null by `report`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from pano3d.errors import UserError
from pano3d.eval.instance_ap import (
    InstanceAPResult,
    InstanceEvalSpec,
    InstanceMatchStats,
    class_agnostic_spec,
    match_scene,
    summarize,
    to_class_agnostic,
)
from pano3d.eval.semantic import (
    SCANNET20_CLASS_IDS,
    SCANNET20_CLASS_NAMES,
    SemanticResult,
    confusion_matrix,
    semantic_metrics,
)

OFFICIAL_OUTPUT_NAMES = ("semantic_instance_evaluation.txt", "semantic_label_evaluation.txt")


def read_id_file(path: Path) -> np.ndarray:
    """One integer per line, shape (V,). Raises UserError naming the file and line of a bad entry."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read {path}: {exc}") from None
    lines = text.splitlines()
    try:
        return np.array([int(line) for line in lines], dtype=np.int64)
    except ValueError:
        for number, line in enumerate(lines, start=1):
            try:
                int(line)
            except ValueError:
                raise UserError(
                    f"{path}:{number}: expected one integer per line, got {line[:40]!r}; fix the file"
                ) from None
        raise


def list_scene_files(pred_dir: Path, gt_dir: Path) -> list[tuple[str, Path, Path]]:
    """(scene, prediction file, GT file) for every `*.txt` in the prediction root, sorted by name."""
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    for folder, what in ((pred_dir, "--pred"), (gt_dir, "--gt")):
        if not folder.is_dir():
            raise UserError(f"{what} folder {folder} does not exist")
    files = sorted(p for p in pred_dir.glob("*.txt") if p.is_file() and p.name not in OFFICIAL_OUTPUT_NAMES)
    if not files:
        raise UserError(f"no result files (*.txt) found in {pred_dir}")
    result = []
    for pred_file in files:
        gt_file = gt_dir / pred_file.name
        if not gt_file.is_file():
            raise UserError(f"result file {pred_file.name} does not match any GT file in {gt_dir}")
        result.append((pred_file.stem, pred_file, gt_file))
    return result


def read_instance_predictions(
    pred_file: Path, pred_root: Path, num_vertices: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read one scene's instance prediction list and its masks.

    Returns masks (P, V) bool, labels (P,) int64, confidences (P,) float64, in file order.
    """
    root = Path(os.path.abspath(pred_root))
    try:
        lines = pred_file.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read {pred_file}: {exc}") from None
    entries: dict[Path, tuple[int, float]] = {}
    for number, line in enumerate(lines, start=1):
        parts = line.split(" ")
        where = f"{pred_file}:{number}"
        if len(parts) != 3:
            raise UserError(
                f"{where}: expected '<relative mask path> <label id> <confidence>', got {line[:60]!r}"
            )
        if Path(parts[0]).is_absolute():
            raise UserError(f"{where}: the mask path must be relative to the prediction file")
        mask_file = Path(os.path.abspath(pred_file.parent / parts[0]))  # like the official check: no symlinks
        if root != mask_file and root not in mask_file.parents:
            raise UserError(f"{where}: mask {parts[0]} points outside the prediction folder {root}")
        try:
            label = int(float(parts[1]))
            confidence = float(parts[2])
        except ValueError:
            raise UserError(
                f"{where}: label id and confidence must be numbers, got {parts[1]!r} {parts[2]!r}"
            ) from None
        if not math.isfinite(confidence):
            raise UserError(f"{where}: confidence must be finite, got {parts[2]!r}")
        entries[mask_file] = (label, confidence)
    masks = np.zeros((len(entries), num_vertices), bool)
    labels = np.zeros(len(entries), np.int64)
    confidences = np.zeros(len(entries), np.float64)
    for i, (mask_file, (label, confidence)) in enumerate(entries.items()):
        mask = read_id_file(mask_file)
        if len(mask) != num_vertices:
            raise UserError(
                f"{mask_file}: {len(mask)} lines but the mesh has {num_vertices} vertices; "
                "each mask needs one 0/1 per vertex of *_vh_clean_2.ply"
            )
        masks[i] = mask != 0
        labels[i] = label
        confidences[i] = confidence
    return masks, labels, confidences


def instance_stats_from_folders(
    gt_dir: Path, pred_dir: Path, spec: InstanceEvalSpec | None = None, class_agnostic: bool = False
) -> tuple[InstanceMatchStats, InstanceEvalSpec, list[str]]:
    """Match every scene of an official-format instance prediction folder; returns pooled stats."""
    spec = spec or InstanceEvalSpec()
    parts, scenes = [], []
    for scene, pred_file, gt_file in list_scene_files(pred_dir, gt_dir):
        gt_ids = read_id_file(gt_file)
        masks, labels, confidences = read_instance_predictions(pred_file, Path(pred_dir), len(gt_ids))
        scene_spec = spec
        if class_agnostic:
            gt_ids, labels, scene_spec = to_class_agnostic(gt_ids, labels, spec)
        parts.append(match_scene(gt_ids, masks, labels, confidences, scene_spec))
        scenes.append(scene)
    used = class_agnostic_spec(spec) if class_agnostic else spec
    return InstanceMatchStats.merge(parts), used, scenes


def semantic_confusion_from_folders(
    gt_dir: Path, pred_dir: Path, class_ids=SCANNET20_CLASS_IDS
) -> tuple[np.ndarray, list[str]]:
    """Pooled (C, C + 1) confusion over all scenes of an official-format semantic prediction folder."""
    total = np.zeros((len(class_ids), len(class_ids) + 1), np.int64)
    scenes = []
    for scene, pred_file, gt_file in list_scene_files(pred_dir, gt_dir):
        gt, pred = read_id_file(gt_file), read_id_file(pred_file)
        if gt.shape != pred.shape:
            raise UserError(f"{pred_file}: {len(pred)} predicted values but {gt_file} has {len(gt)} vertices")
        total += confusion_matrix(gt, pred, class_ids)
        scenes.append(scene)
    return total, scenes


def instance_result_dict(result: InstanceAPResult, spec: InstanceEvalSpec) -> dict:
    """The `instance` block of the fixtures' expected.json."""
    return {
        "all_ap": result.ap,
        "all_ap_50": result.ap50,
        "all_ap_25": result.ap25,
        "overlaps": list(result.overlaps),
        "classes": {
            name: {
                "class_id": int(class_id),
                "ap": result.per_class_ap[name],
                "ap50": result.per_class_ap50[name],
                "ap25": result.per_class_ap25[name],
                "ap_per_overlap": [float(v) for v in result.ap_per_overlap[i]],
            }
            for i, (name, class_id) in enumerate(zip(spec.class_names, spec.class_ids))
        },
    }


def semantic_result_dict(result: SemanticResult, class_ids) -> dict:
    """The `semantic` block of the fixtures' expected.json (without the confusion matrix)."""
    classes = {}
    for i, (name, class_id) in enumerate(zip(result.class_names, class_ids)):
        classes[name] = {
            "class_id": int(class_id), "iou": float(result.iou[i]), "acc": float(result.acc[i]),
            "tp": int(result.tp[i]), "fp": int(result.fp[i]), "fn": int(result.fn[i]),
            "gt_count": int(result.tp[i] + result.fn[i]),
        }  # fmt: skip
    return {"miou": result.miou, "macc": result.macc, "classes": classes}


def evaluate_instance_folders(
    gt_dir: Path, pred_dir: Path, class_agnostic: bool = False, spec: InstanceEvalSpec | None = None
) -> tuple[dict, str]:
    """Drop-in for `evaluate_semantic_instance.py`: returns (result dict, printed table)."""
    stats, spec, _ = instance_stats_from_folders(gt_dir, pred_dir, spec, class_agnostic=class_agnostic)
    result = summarize(stats, spec)
    line = "#" * 64
    rows = [line, f"{'what':<15}:{'AP':>15}{'AP_50%':>15}{'AP_25%':>15}", line]
    for name in spec.class_names:
        rows.append(
            f"{name:<15}:{result.per_class_ap[name]:>15.3f}{result.per_class_ap50[name]:>15.3f}"
            f"{result.per_class_ap25[name]:>15.3f}"
        )
    rows.append("-" * 64)
    rows.append(f"{'average':<15}:{result.ap:>15.3f}{result.ap50:>15.3f}{result.ap25:>15.3f}")
    return {"instance": instance_result_dict(result, spec)}, "\n".join(rows)


def evaluate_semantic_folders(
    gt_dir: Path, pred_dir: Path, class_ids=SCANNET20_CLASS_IDS, class_names=SCANNET20_CLASS_NAMES
) -> tuple[dict, str]:
    """Drop-in for `evaluate_semantic_label.py` plus mIoU and mAcc: returns (result dict, printed table)."""
    confusion, _ = semantic_confusion_from_folders(gt_dir, pred_dir, class_ids)
    result = semantic_metrics(confusion, class_names)
    rows = ["classes          IoU", "-" * 28]
    for i, name in enumerate(class_names):
        denom = int(result.tp[i] + result.fp[i] + result.fn[i])
        rows.append(f"{name:<14s}: {result.iou[i]:>5.3f}   ({int(result.tp[i]):>6d}/{denom:<6d})")
    rows.append("-" * 28)
    rows.append(f"{'mIoU':<14s}: {result.miou:>5.3f}")
    rows.append(f"{'mAcc':<14s}: {result.macc:>5.3f}")
    out = {"semantic": semantic_result_dict(result, class_ids)}
    out["semantic"]["confusion_rows_gt_cols_pred"] = confusion.tolist()
    return out, "\n".join(rows)
