"""Evaluation reports: metrics from per-scene sufficient statistics, JSON I/O, shard merging, tables.

A report (the `-o metrics.json` of `pano3d eval`) is
    {"format": FORMAT, "protocols": [...], "classes": {"ids", "names", "thing_ids"}, "options": {...},
     "scenes": {name: {"stats": {protocol: stats}, "metrics": {protocol: metrics}}},
     "aggregate": {protocol: metrics}}
and, where the predictions were refined (`--refine`), each scene's `RefineReport` as
`scenes[name]["refine"]` and their totals as `refine` (`refine_summary`).
`stats` are the outputs of `pano3d.eval.protocols.*_scene` (confusion matrices, voxel counts, instance match
lists, per-frame depth values, per-scene PQ). `aggregate` is recomputed from all scenes' stats, sorted by
scene name, so merging shards (`merge_reports`) gives exactly the numbers of a single run.
Units: IoU / Acc / AP / PQ are fractions in [0, 1]; AbsRel and Inlier<1.03 are percentages (IGGT);
camera metrics carry their units in their names and in their "units" entry (percent, degrees).
Pooling: UNITE and voxel / 2D confusions and instance matches are pooled over scenes; depth metrics are the
mean over scenes of the per-scene mean over frames; PQ / SQ / RQ and the camera metrics are the mean over
scenes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pano3d.errors import UserError
from pano3d.eval.cameras import camera_metrics
from pano3d.eval.confidence import aggregate_confidence
from pano3d.eval.instance_ap import InstanceEvalSpec, InstanceMatchStats, summarize
from pano3d.eval.reference import reference_lines, references_for
from pano3d.eval.semantic import folder_miou_from_confusion, semantic_metrics
from pano3d.eval.voxel import VoxelCounts
from pano3d.utils.atomic import atomic_write_text

FORMAT = "pano3d-eval-v1"
PROTOCOLS = ("unite", "iggt", "pq", "cameras")


def _finite_mean(values) -> float:
    arr = np.asarray([np.nan if v is None else v for v in values], np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if len(arr) else float("nan")


def _semantic_block(confusion, names, prefix: str) -> dict:
    result = semantic_metrics(np.asarray(confusion, np.int64), names)
    return {
        f"miou{prefix}": result.miou,
        f"macc{prefix}": result.macc,
        "classes": {
            n: {"iou": float(result.iou[i]), "acc": float(result.acc[i])} for i, n in enumerate(names)
        },
    }


def _ap_block(stats_list: list[dict], names: tuple[str, ...], ids: tuple[int, ...]) -> dict:
    spec = InstanceEvalSpec(ids, names)
    merged = InstanceMatchStats.merge(InstanceMatchStats.from_json(s) for s in stats_list)
    result = summarize(merged, spec)
    out = {"ap": result.ap, "ap50": result.ap50, "ap25": result.ap25}
    if len(names) > 1:
        out["classes"] = {
            n: {
                "ap": result.per_class_ap[n],
                "ap50": result.per_class_ap50[n],
                "ap25": result.per_class_ap25[n],
            }
            for n in names
        }
    return out


def unite_metrics(stats: list[dict], classes: dict) -> dict:
    names = tuple(classes["names"])
    confusion = sum(np.asarray(s["semantic_confusion"], np.int64) for s in stats)
    out = _semantic_block(confusion, names, "3d")
    instances = [s["instances"] for s in stats if s.get("instances")]
    if instances:
        out["instance_agnostic"] = _ap_block([i["agnostic"] for i in instances], ("instance",), (1,))
        if all(i.get("class_aware") for i in instances):
            things = set(classes["thing_ids"])
            pairs = [(k + 1, n) for k, (c, n) in enumerate(zip(classes["ids"], names)) if c in things]
            out["instance_class_aware"] = _ap_block(
                [i["class_aware"] for i in instances], tuple(p[1] for p in pairs), tuple(p[0] for p in pairs)
            )
    return out


def iggt_metrics(stats: list[dict], classes: dict) -> dict:
    names = tuple(classes["names"])
    out: dict[str, Any] = {}
    per_frame_keys = ("depth_abs_rel", "depth_inlier_103", "depth_delta_125", "mvd_abs_rel", "mvd_inlier_103",
                      "mvd_delta_125", "matched_miou", "matched_macc")  # fmt: skip
    for key in per_frame_keys:
        per_scene = [_finite_mean(s[key]) for s in stats if key in s]
        if per_scene:
            out[key] = _finite_mean(per_scene)
    scenes_matched = [s["matched_scene"] for s in stats if "matched_scene" in s]
    if scenes_matched:
        out["matched_scene_miou"] = _finite_mean([m["miou"] for m in scenes_matched])
        out["matched_scene_macc"] = _finite_mean([m["macc"] for m in scenes_matched])
    with_2d = [s["confusion_2d"] for s in stats if "confusion_2d" in s]
    if with_2d:
        confusion_2d = sum(np.asarray(c, np.int64) for c in with_2d)
        block = _semantic_block(confusion_2d, names, "2d")
        out["miou2d"], out["macc2d"] = block["miou2d"], block["macc2d"]
        # panoptic-lifting's folder mIoU (rare classes and unpredicted pixels dropped), same pooled pixels
        out["miou2d_pl_folders"] = folder_miou_from_confusion(confusion_2d)[0]
        out["classes_2d"] = block["classes"]
    with_confidence = [s["confidence"] for s in stats if s.get("confidence")]
    if with_confidence:
        out["confidence"] = aggregate_confidence(with_confidence)
        out["confidence_auroc"] = out["confidence"]["auroc"]
    with_voxel = [s["voxel"] for s in stats if "voxel" in s]
    if with_voxel:
        counts = VoxelCounts(
            *(sum(np.asarray(v[k], np.int64) for v in with_voxel) for k in ("tp", "fp", "fn"))
        )
        out["miou3d_voxel"] = counts.miou()
        out["classes_voxel"] = {n: {"iou": float(v)} for n, v in zip(names, counts.iou())}
    return out


def pq_metrics(stats: list[dict], classes: dict) -> dict:
    return {key: _finite_mean([s[key] for s in stats]) for key in ("pq", "sq", "rq", "pq_things", "pq_stuff")}


def cameras_metrics(stats: list[dict], classes: dict) -> dict:
    return camera_metrics(stats)


_METRICS = {"unite": unite_metrics, "iggt": iggt_metrics, "pq": pq_metrics, "cameras": cameras_metrics}
# a line under a protocol's table header that names the units of its new-style columns
_UNITS_LINE = {
    "cameras": "units: rra / rta in percent of frame pairs, auc_30 in percent, "
    "ate in percent of the trajectory extent, focal in percent"
}


def metrics_for(protocol: str, stats: list[dict], classes: dict) -> dict:
    return _METRICS[protocol](stats, classes)


def refine_summary(per_scene: dict[str, dict]) -> dict:
    """Totals over scenes' `RefineReport` dicts: scenes refined / kept, frames and frames registered,
    mean reprojection error (px) before / after over the refined scenes, seconds spent."""
    done = [r for r in per_scene.values() if r.get("status") == "refined"]
    return {
        "scenes": len(per_scene),
        "refined": len(done),
        "kept": len(per_scene) - len(done),
        "matchers": sorted({str(r.get("matcher", "")) for r in per_scene.values()}),
        "frames": sum(int(r.get("frames", 0)) for r in per_scene.values()),
        "registered": sum(int(r.get("registered", 0)) for r in done),
        "error_before": _finite_mean([r.get("error_before") for r in done]),
        "error_after": _finite_mean([r.get("error_after") for r in done]),
        "seconds": float(sum(float(r.get("seconds", 0.0)) for r in per_scene.values())),
    }


def build_report(
    scene_stats: dict[str, dict[str, dict]],
    protocols,
    classes: dict,
    options: dict,
    refine: dict[str, dict] | None = None,
) -> dict:
    """Full report from {scene: {protocol: stats}}; per-scene and aggregate metrics, scenes sorted by
    name; `refine`: {scene: RefineReport dict} of the scenes whose prediction says what --refine did."""
    refine = refine or {}
    names = sorted(scene_stats)
    scenes = {
        name: {
            "stats": scene_stats[name],
            "metrics": {
                p: metrics_for(p, [scene_stats[name][p]], classes)
                for p in protocols
                if p in scene_stats[name]
            },
        }
        for name in names
    }
    for name in names:
        if name in refine:
            scenes[name]["refine"] = refine[name]
    aggregate = {}
    for protocol in protocols:
        stats = [scene_stats[n][protocol] for n in names if protocol in scene_stats[n]]
        if stats:
            aggregate[protocol] = metrics_for(protocol, stats, classes)
    report = {
        "format": FORMAT,
        "protocols": list(protocols),
        "references": references_for(protocols, options),
        "classes": classes,
        "options": options,
        "num_scenes": len(names),
        "scenes": scenes,
        "aggregate": aggregate,
    }
    if refine:
        report["refine"] = refine_summary({n: refine[n] for n in names if n in refine})
    return report


def load_report(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"shard file {path} not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"cannot read {path} as a pano3d eval report: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UserError(f"{path} is not a pano3d eval report (expected format {FORMAT!r})")
    return data


def merge_reports(paths) -> dict:
    """One report from several shard reports of the same run (same protocols, classes and options)."""
    reports = [(Path(p), load_report(p)) for p in paths]
    if not reports:
        raise UserError("--merge needs at least one shard file")
    first_path, first = reports[0]
    scene_stats: dict[str, dict] = {}
    refine: dict[str, dict] = {}
    for path, report in reports:
        for key in ("protocols", "classes", "options"):
            if report[key] != first[key]:
                raise UserError(f"{path} and {first_path} differ in '{key}'; merge shards of one run only")
        for name, scene in report["scenes"].items():
            if name in scene_stats:
                raise UserError(f"scene {name} appears in more than one shard (second time in {path})")
            scene_stats[name] = scene["stats"]
            if "refine" in scene:
                refine[name] = scene["refine"]
    merged = build_report(scene_stats, first["protocols"], first["classes"], first["options"], refine)
    runs = [report.get("run") for _, report in reports]
    hashes = {str((run or {}).get("prediction", {}).get("model_hash")) for run in runs
              if isinstance((run or {}).get("prediction"), dict)}  # fmt: skip
    if len(hashes) > 1:
        raise UserError("the shards were predicted by different model folders (model_hash differs)")
    if runs[0] is not None:
        merged["run"] = runs[0]
    return merged


def _json_safe(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    return value


def write_json(path: str | Path, data: dict) -> None:
    """Atomic JSON write; NaN / inf become null."""
    atomic_write_text(path, json.dumps(_json_safe(data), indent=1, allow_nan=False) + "\n")


def _fmt(value, scale: float = 100.0) -> str:
    return "   n/a" if value is None or not math.isfinite(value) else f"{value * scale:6.2f}"


def format_table(report: dict) -> str:
    """Human-readable summary: one row per scene and an aggregate row per protocol (values in %)."""
    columns = {
        "unite": [("miou3d", 100), ("macc3d", 100), ("ap", 100), ("ap50", 100), ("ap25", 100)],
        "iggt": [("depth_abs_rel", 1), ("depth_inlier_103", 1), ("depth_delta_125", 1), ("mvd_abs_rel", 1),
                 ("mvd_inlier_103", 1), ("miou2d", 100), ("macc2d", 100), ("matched_miou", 100),
                 ("matched_macc", 100), ("miou3d_voxel", 100), ("confidence_auroc", 100)],
        "pq": [("pq", 100), ("sq", 100), ("rq", 100)],
        "cameras": [("rra_5", 1), ("rra_15", 1), ("rra_30", 1), ("rta_5", 1), ("rta_15", 1), ("rta_30", 1),
                    ("auc_30", 1), ("ate_percent_of_extent", 1), ("focal_error_percent", 1)],
    }  # fmt: skip

    def lookup(metrics: dict, key: str):
        if key in ("ap", "ap50", "ap25"):
            return metrics.get("instance_agnostic", {}).get(key)
        return metrics.get(key)

    lines = []
    for protocol in report["protocols"]:
        cols = columns[protocol]
        width = max([len("scene"), *(len(n) for n in report["scenes"])]) + 2
        header = f"{'scene':<{width}}" + "".join(f"{name:>{max(len(name), 6) + 2}}" for name, _ in cols)
        units = [_UNITS_LINE[protocol]] if protocol in _UNITS_LINE else []
        lines += [f"[{protocol}]", *reference_lines(report, protocol), *units, header, "-" * len(header)]
        rows = [(n, s["metrics"].get(protocol)) for n, s in report["scenes"].items()]
        rows.append(("ALL", report["aggregate"].get(protocol)))
        for name, metrics in rows:
            if metrics is None:
                continue
            cells = "".join(
                f"{_fmt(lookup(metrics, key), scale):>{max(len(key), 6) + 2}}" for key, scale in cols
            )
            lines.append(f"{name:<{width}}{cells}")
        lines.append("")
    if "refine" in report:
        lines += refine_lines(report)
    return "\n".join(lines)


def refine_lines(report: dict) -> list[str]:
    """The [refine] block of `format_table`: one line per scene (its `RefineReport`) and the totals."""
    lines = ["[refine]"]
    width = max(len(n) for n in report["scenes"]) + 2
    for name, scene in report["scenes"].items():
        r = scene.get("refine")
        if r is None:
            continue
        if r.get("status") == "refined":
            text = (f"{r['registered']}/{r['frames']} frames registered by {r['method']}, reprojection "
                    f"error {r['error_before']:.2f} -> {r['error_after']:.2f} px")  # fmt: skip
        else:
            text = f"kept the model's cameras ({r.get('reason', '')})"
        lines.append(f"{name:<{width}}{text}, {float(r.get('seconds', 0.0)):.1f} s")
    total = report["refine"]
    lines.append(
        f"{'ALL':<{width}}{total['refined']}/{total['scenes']} scenes refined, {total['registered']}/"
        f"{total['frames']} frames registered, {total['seconds']:.1f} s"
    )
    return [*lines, ""]
