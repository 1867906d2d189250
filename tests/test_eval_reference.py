"""Every check of tests/fixtures/eval_reference (numbers from the unmodified IGGT and panoptic-lifting code,
see its README) against our functions, and the reference table that reports carry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pano3d.eval.depth import per_view_depth_metrics
from pano3d.eval.matched_instances import matched_instances, per_frame_matched_instances
from pano3d.eval.panoptic_quality import scene_panoptic_quality
from pano3d.eval.protocols import IggtOptions, PqOptions, iggt_scene, pq_scene
from pano3d.eval.reference import IGGT, PANOPTIC_LIFTING, references_for
from pano3d.eval.report import iggt_metrics
from pano3d.eval.scene import SceneGroundTruth, ScenePrediction
from pano3d.eval.semantic import evaluate_labels, folder_miou_panoptic_lifting

ROOT = Path(__file__).parent / "fixtures" / "eval_reference"
CASES = sorted(p.name for p in ROOT.iterdir() if p.is_dir())
EXACT = 1e-9  # the tolerance of the checks with status "differs" that we reproduce as options


class Case:
    def __init__(self, name: str):
        self.inputs = dict(np.load(ROOT / name / "inputs.npz"))
        self.checks = json.loads((ROOT / name / "expected.json").read_text())["checks"]
        self.class_ids = tuple(int(c) for c in self.inputs["class_ids"])
        self.thing_ids = tuple(int(c) for c in self.inputs["thing_ids"])
        self.stuff_ids = tuple(c for c in self.class_ids if c not in self.thing_ids)
        self.names = tuple(str(n) for n in self.inputs["class_names"])
        self.used: set[str] = set()

    def has_depth(self) -> bool:
        return "gt_depth" in self.inputs

    def expect(self, key: str, actual, tol: float | None = None) -> None:
        check = self.checks[key]
        self.used.add(key)
        tol = check["tol"] if tol is None else tol
        expected = check["value"]
        if isinstance(expected, list):
            actual = np.asarray(actual, np.float64)
            assert len(actual) == len(expected), key
            for i, e in enumerate(expected):
                if e is None:  # NaN in the reference (a frame or class without data)
                    assert not np.isfinite(actual[i]), f"{key}[{i}]: expected NaN, got {actual[i]}"
                else:
                    assert abs(actual[i] - e) <= tol, f"{key}[{i}]: {actual[i]} vs {e}"
        else:
            assert abs(float(actual) - expected) <= tol, f"{key}: {actual} vs {expected}"

    def scene(self) -> tuple[SceneGroundTruth, ScenePrediction]:
        gt_sem = self.inputs["gt_semantic"]
        n, h, w = gt_sem.shape
        depth = self.inputs.get("gt_depth", np.ones((n, h, w)))
        gt = SceneGroundTruth(
            "case", depth, np.repeat(np.eye(3)[None], n, 0), np.repeat(np.eye(4)[None], n, 0), gt_sem,
            self.inputs["gt_instance"], self.class_ids, self.names, self.thing_ids,
        )  # fmt: skip
        pred = ScenePrediction(
            semantic=self.inputs["pred_semantic"], instance=self.inputs["pred_instance"],
            depth=self.inputs.get("pred_depth"),
        )  # fmt: skip
        return gt, pred


@pytest.fixture(params=CASES)
def case(request) -> Case:
    return Case(request.param)


def check_depth(case: Case) -> None:
    if not case.has_depth():
        return
    gt, pred = case.inputs["gt_depth"], case.inputs["pred_depth"]
    result = per_view_depth_metrics(gt, pred)
    case.expect("depth.abs_rel", result.abs_rel)
    case.expect("depth.inlier_103", result.inlier_103)
    case.expect("depth.per_frame_abs_rel", result.per_frame_abs_rel)
    case.expect("depth.per_frame_inlier_103", result.per_frame_inlier_103)
    case.expect("depth.per_frame_scale", result.scales)
    # delta < 1.25 is computed in float64 by IGGT: exact
    case.expect("depth.delta_125", result.delta_125, EXACT)
    case.expect("depth.per_frame_delta_125", result.per_frame_delta_125, EXACT)
    cut = per_view_depth_metrics(gt, pred, gt_percentile_cut=99)
    case.expect("depth_cut99.abs_rel", cut.abs_rel)
    case.expect("depth_cut99.inlier_103", cut.inlier_103)
    case.expect("depth_cut99.per_frame_abs_rel", cut.per_frame_abs_rel)


def check_iggt_protocol(case: Case) -> None:
    """The protocol's default GT cut is IGGT's demo loader (99th percentile of the whole map); without the
    cut it equals SceneEvaluator on the raw GT (the fixture's `depth.protocol.*`)."""
    gt, pred = case.scene()
    classes = {"ids": list(case.class_ids), "names": list(case.names), "thing_ids": list(case.thing_ids)}
    raw = iggt_metrics([iggt_scene(gt, pred, IggtOptions(gt_percentile_cut=None))], classes)
    default = iggt_metrics([iggt_scene(gt, pred)], classes)
    case.expect("semantic2d.protocol.miou", raw["miou2d"])
    folders = case.checks["semantic2d.miou_pl_folders"]["value"]
    assert raw["miou2d_pl_folders"] == pytest.approx(folders, abs=EXACT)
    frames = case.checks["matched.per_frame_miou"]["value"]
    assert default["matched_miou"] == pytest.approx(np.mean(frames), abs=EXACT)
    case.expect("matched.scene_miou", default["matched_scene_miou"], EXACT)
    case.expect("matched.scene_macc", default["matched_scene_macc"], EXACT)
    if case.has_depth():
        case.expect("depth.protocol.abs_rel", raw["depth_abs_rel"])
        case.expect("depth.protocol.inlier_103", raw["depth_inlier_103"])
        case.expect("depth_cut99.abs_rel", default["depth_abs_rel"])
        case.expect("depth_cut99.inlier_103", default["depth_inlier_103"])
    else:
        assert "depth_abs_rel" not in default


def check_semantic(case: Case) -> None:
    gt, pred = case.inputs["gt_semantic"], case.inputs["pred_semantic"]
    result = evaluate_labels(gt, pred, case.class_ids, case.names)
    case.expect("semantic2d.miou", result.miou)
    case.expect("semantic2d.iou_per_class", result.iou)
    miou, _ = folder_miou_panoptic_lifting(gt, pred, case.class_ids)
    case.expect("semantic2d.miou_pl_folders", miou, EXACT)


def check_panoptic(case: Case) -> None:
    args = (case.inputs["gt_semantic"], case.inputs["gt_instance"], case.inputs["pred_semantic"],
            case.inputs["pred_instance"], case.thing_ids, case.stuff_ids)  # fmt: skip
    result = scene_panoptic_quality(*args)
    for key in ("pq", "sq", "rq", "pq_things", "pq_stuff"):
        case.expect(f"pq.{key}", getattr(result, key))
    for key in ("tp", "fp", "fn"):
        case.expect(f"pq.{key}_total", sum(c[key] for c in result.per_class.values()))
    gt, pred = case.scene()
    protocol = pq_scene(gt, pred)
    for key in ("pq", "sq", "rq"):
        case.expect(f"pq.protocol.{key}", protocol[key])
    stock = scene_panoptic_quality(*args, float32_areas=True)
    for key in ("pq", "sq", "rq"):
        case.expect(f"pq_float32.{key}", getattr(stock, key), 1e-12)
    assert pq_scene(gt, pred, PqOptions(float32_areas=True))["pq"] == stock.pq
    if "pq_pred_void_as_class0.pq" in case.checks:
        void_class = scene_panoptic_quality(*args, pred_void_as_stuff=True)
        case.expect("pq_pred_void_as_class0.pq", void_class.pq, EXACT)


def check_matched(case: Case) -> None:
    gt, pred = case.inputs["gt_instance"], case.inputs["pred_instance"]
    frames = per_frame_matched_instances(gt, pred)
    case.expect("matched.per_frame_miou", [m.miou for m in frames], EXACT)
    case.expect("matched.per_frame_macc", [m.macc for m in frames], EXACT)
    case.expect("matched.per_frame_num_matches", [m.num_matches for m in frames], 0)
    scene = matched_instances(gt, pred)
    case.expect("matched.scene_miou", scene.miou, EXACT)
    case.expect("matched.scene_macc", scene.macc, EXACT)


CHECKERS = (check_depth, check_iggt_protocol, check_semantic, check_panoptic, check_matched)


@pytest.mark.parametrize("checker", CHECKERS, ids=lambda f: f.__name__)
def test_reference_numbers(case, checker):
    checker(case)


def test_every_fixture_check_is_compared(case):
    """No check of a case is left out: together the checkers compare every key of its expected.json."""
    for checker in CHECKERS:
        checker(case)
    assert case.used == set(case.checks)


def test_valid_pixel_percentile_is_not_iggts_cut():
    """The old cut (percentile of the valid pixels) misses IGGT's numbers wherever GT has holes."""
    case = Case("c01_basic")
    gt, pred = case.inputs["gt_depth"], case.inputs["pred_depth"]
    old = per_view_depth_metrics(gt, pred, 99, percentile_over="valid")
    expected = case.checks["depth_cut99.abs_rel"]["value"]
    assert abs(old.abs_rel - expected) > 1e-4


def test_references_name_the_fixture_commits():
    refs = references_for(("unite", "iggt", "pq"), {})
    assert refs["iggt"]["code"][0] == {**IGGT, "functions": refs["iggt"]["code"][0]["functions"]}
    assert IGGT["commit"] == "bec6604eb1972d1e8da8cf8315f773d9a321a25b"
    assert PANOPTIC_LIFTING["commit"] == "b8ad4f5941ed0158f365d2c19facc86fbae2061e"
    assert "float64" in refs["pq"]["differs"]
    strict = references_for(("iggt",), {"iggt": {"gt_percentile_cut": None, "nonfinite": "strict"}})
    assert "no GT percentile cut" in strict["iggt"]["differs"] and "strict" in strict["iggt"]["differs"]
