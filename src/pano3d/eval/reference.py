"""Which public reference code each `pano3d eval` protocol reproduces (repository, commit, functions).

`references_for(protocols, options)` is written into every report (`"references"`) and printed above each
protocol's table, so a number can be traced to the code it equals. `matches` says what is reproduced under
the options of the run; `differs` lists the choices that are ours (docs/evaluation.md has the full table).
"""

from __future__ import annotations

SCANNET = {"repo": "ScanNet/ScanNet", "commit": "3830fce7f8b2e48ef047ef7fd76ea5f62903f51c"}
IGGT = {"repo": "lifuguan/IGGT_official", "commit": "bec6604eb1972d1e8da8cf8315f773d9a321a25b"}
PANOPTIC_LIFTING = {"repo": "nihalsid/panoptic-lifting", "commit": "b8ad4f5941ed0158f365d2c19facc86fbae2061e"}


def _unite(options: dict) -> dict:
    return {
        "code": [
            {**SCANNET, "functions": ["BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py",
                                      "BenchmarkScripts/3d_evaluation/evaluate_semantic_label.py"]},
        ],  # fmt: skip
        "matches": "instance AP / AP50 / AP25 and vertex IoU / mAcc on the mesh labels (ScanNet scripts)",
        "differs": "lifting to the mesh (GT depth, voxel averaging, kNN) has no public code (UNITE paper)"
        + ("; lifted with the predicted points after Sim(3), not GT depth (--unite-lift predicted)"
           if options.get("unite", {}).get("lift", "gt") == "predicted" else ""),
    }  # fmt: skip


def _iggt(options: dict) -> dict:
    iggt = options.get("iggt", {})
    cut = iggt.get("gt_percentile_cut", 99.0)
    over = iggt.get("percentile_over", "map")
    nonfinite = iggt.get("nonfinite", "iggt")
    differs = ["MVD (one scale per sequence) and voxel 3D mIoU: no public code (paper text)"]
    if cut is None:
        differs.append("no GT percentile cut (IGGT's demo loader cuts GT above its 99th percentile)")
    elif cut != 99.0 or over != "map":
        differs.append(f"GT cut at percentile {cut} over {over!r} pixels (IGGT: 99 over the whole map)")
    if nonfinite != "iggt":
        differs.append("non-finite depth scored strictly (IGGT: NaN predictions add 0, +inf GT is valid)")
    return {
        "code": [
            {**IGGT, "functions": ["iggt/metrics.py:DepthEvaluator",
                                   "iggt/metrics.py:evaluate_matched_instances",
                                   "iggt/datasets/utils/misc.py:threshold_depth_map"]},
            {**PANOPTIC_LIFTING,
             "functions": ["util/metrics.py:ConfusionMatrix (robust=0, class 0 ignored)"]},
        ],  # fmt: skip
        "matches": "per-view AbsRel / Inlier<1.03 / delta<1.25, matched-instance mIoU / mAcc, 2D mIoU / mAcc",
        "differs": "; ".join(differs),
    }


def _pq(options: dict) -> dict:
    pq = options.get("pq", {})
    matches = "scene PQ / SQ / RQ (calculate_panoptic_quality_folders)"
    variants = []
    if pq.get("float32_areas"):
        variants.append("float32 area division (stock torch default dtype)")
    else:
        variants.append("float64 area division (the reference under torch.set_default_dtype(float64))")
    if pq.get("pred_void_as_stuff"):
        variants.append("predicted void is a stuff class (its class 0)")
    else:
        variants.append("predicted void is void (the reference treats a predicted 0 as a stuff class)")
    return {
        "code": [
            {**PANOPTIC_LIFTING, "functions": ["util/panoptic_quality.py:panoptic_quality",
                                               "dataset/preprocessing/preprocess_scannet.py:"
                                               "calculate_panoptic_quality_folders"]},
        ],  # fmt: skip
        "matches": matches,
        "differs": "; ".join(variants),
    }


def _cameras(options: dict) -> dict:
    return {
        "code": [],
        "matches": "RRA / RTA at 5 / 15 / 30 degrees and AUC@30 (mAA over 1..30 degrees of the larger of the "
        "rotation and translation-direction errors) as defined in the VGGT and Pi3 papers",
        "differs": "our code (no reference run); translation direction not folded to min(e, 180 - e); "
        "ATE relative to the largest distance between two GT camera centres; focal error relative to size",
    }


_BUILDERS = {"unite": _unite, "iggt": _iggt, "pq": _pq, "cameras": _cameras}


def references_for(protocols, options: dict) -> dict:
    """{protocol: {"code": [{repo, commit, functions}], "matches": str, "differs": str}}."""
    return {p: _BUILDERS[p](options or {}) for p in protocols if p in _BUILDERS}


def reference_lines(report: dict, protocol: str) -> list[str]:
    """Lines naming the reference code of `protocol` in a report (empty for reports without them)."""
    ref = report.get("references", {}).get(protocol)
    if not ref:
        return []
    lines = [f"reference: {c['repo']} @ {c['commit'][:12]}" for c in ref["code"]]
    return lines + [f"matches: {ref['matches']}", f"ours: {ref['differs']}"]
