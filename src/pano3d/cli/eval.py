"""`pano3d eval`: benchmark protocols on prediction files, the ScanNet benchmark drop-in, shard merging.

    pano3d eval --data DIR (--pred DIR | --model M) [--protocol unite|iggt|pq|all] [-o metrics.json]
                [--shard I/N] [--classes NAME|FILE] [--frames all|linspace|uniform200_first20]
    pano3d eval --merge SHARD.json [SHARD.json ...] -o OUT.json
    pano3d eval scannet-instance --gt DIR --pred DIR [--class-agnostic] [--classes scannet200] [-o FILE.json]
    pano3d eval scannet-semantic --gt DIR --pred DIR [--classes scannet200] [-o FILE.json]
Formats and definitions: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from pano3d.errors import UserError

HELP = "evaluate predictions (UNITE / IGGT / PQ protocols, ScanNet benchmark drop-in, shard merge)"
DROP_IN_MODES = ("scannet-instance", "scannet-semantic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "mode",
        nargs="?",
        choices=DROP_IN_MODES,
        help="official ScanNet benchmark formats (--gt / --pred folders)",
    )
    parser.add_argument("--data", type=Path, help="GT scene folder, or a folder of scene folders")
    parser.add_argument(
        "--pred", type=Path, help="prediction folder (<pred>/<scene>/predictions.npz, or official)"
    )
    parser.add_argument("--model", help="model to run on --data (needs the inference module)")
    parser.add_argument("--gt", type=Path, help="official GT folder (scannet-instance / scannet-semantic)")
    parser.add_argument("--class-agnostic", action="store_true", help="scannet-instance: class-agnostic AP")
    parser.add_argument("--protocol", choices=("unite", "iggt", "pq", "all"), default="all")
    parser.add_argument(
        "--classes",
        help="class set name or file: overrides each scene's meta.json; drop-in default scannet20",
    )
    parser.add_argument("--frames", choices=("all", "linspace", "uniform200_first20"), default="all",
                        help="subset of the predicted frames to evaluate (default all)")  # fmt: skip
    parser.add_argument(
        "--frame-count", type=int, default=20, help="frames kept by --frames linspace / uniform"
    )
    parser.add_argument(
        "--shard", help="evaluate only shard I of N (0-based, scenes sorted by name), e.g. 0/4"
    )
    parser.add_argument("--merge", nargs="+", type=Path, metavar="SHARD.json", help="merge shard reports")
    parser.add_argument(
        "--min-region-size", type=int, default=100, help="instance AP minimum size [vertices]"
    )
    parser.add_argument("--voxel-size", type=float, default=0.1, help="IGGT voxel size [m]")
    parser.add_argument(
        "--min-confidence", type=float, default=None, help="IGGT: drop predicted points below"
    )
    parser.add_argument("--no-align", action="store_true", help="IGGT: skip the Sim(3) alignment")
    add_reference_arguments(parser)
    parser.add_argument("-o", "--output", type=Path, help="write the results as JSON")
    parser.add_argument("--quiet", action="store_true", help="no table and no progress bar")


def add_reference_arguments(parser: argparse.ArgumentParser) -> None:
    """Options that select the reference behaviour or our deviation (docs/evaluation.md, table)."""
    parser.add_argument("--gt-percentile-cut", type=float, default=99.0,
                        help="IGGT: drop GT above its own q-th percentile (IGGT's loader: 99; <= 0: no cut)")
    parser.add_argument("--percentile-over", choices=("map", "valid"), default="map",
                        help="IGGT cut: percentile of the whole map, zeros included (IGGT), or valid pixels")
    parser.add_argument("--depth-nonfinite", choices=("iggt", "strict"), default="iggt",
                        help="IGGT: NaN / inf depth rules of IGGT, or strict (NaN prediction = error)")
    parser.add_argument("--pq-float32", action="store_true",
                        help="PQ: float32 area division as a stock panoptic-lifting run")
    parser.add_argument("--pq-void-as-class", action="store_true",
                        help="PQ: predicted void is a stuff class (panoptic-lifting's predicted class 0)")


def _reference_options(args: argparse.Namespace):
    """(IGGT depth keyword arguments, PqOptions) from `add_reference_arguments`."""
    from pano3d.eval.protocols import PqOptions

    cut = args.gt_percentile_cut if args.gt_percentile_cut > 0 else None
    depth = {"gt_percentile_cut": cut, "percentile_over": args.percentile_over,
             "nonfinite": args.depth_nonfinite}  # fmt: skip
    return depth, PqOptions(float32_areas=args.pq_float32, pred_void_as_stuff=args.pq_void_as_class)


def _parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise UserError(f"--shard {text!r}: expected I/N with integers, e.g. 0/4") from None
    if count < 1 or not 0 <= index < count:
        raise UserError(f"--shard {text!r}: need N >= 1 and 0 <= I < N")
    return index, count


def _emit(data: dict, table: str, args: argparse.Namespace) -> int:
    from pano3d.eval.report import write_json

    if not args.quiet:
        print(table)
    if args.output:
        write_json(args.output, data)
        if not args.quiet:
            print(f"wrote {args.output}")
    return 0


def _run_drop_in(args: argparse.Namespace) -> int:
    from pano3d.classes import load_class_set
    from pano3d.eval.instance_ap import InstanceEvalSpec
    from pano3d.eval.scannet_format import evaluate_instance_folders, evaluate_semantic_folders

    if args.gt is None or args.pred is None:
        raise UserError(f"'pano3d eval {args.mode}' needs --gt DIR and --pred DIR")
    classes = load_class_set(args.classes) if args.classes else load_class_set("scannet20")
    if args.mode == "scannet-instance":
        names = tuple(classes.name_of(i) for i in classes.thing_ids)
        spec = InstanceEvalSpec(classes.thing_ids, names, min_region_size=args.min_region_size)
        data, table = evaluate_instance_folders(args.gt, args.pred, args.class_agnostic, spec)
    else:
        if args.class_agnostic:
            raise UserError("--class-agnostic applies to scannet-instance only")
        data, table = evaluate_semantic_folders(args.gt, args.pred, classes.ids, classes.names)
    return _emit(data, table, args)


def _model_predictions(model: str):
    try:
        predictor = importlib.import_module("pano3d.inference.predictor")
    except ImportError:
        raise UserError(
            "--model needs the inference module (pano3d.inference.predictor), which is not available; "
            "run 'pano3d predict' and pass its outputs with --pred DIR"
        ) from None
    hook = getattr(predictor, "predict_for_eval", None)
    if hook is None:
        raise UserError(
            "--model needs the inference module's pano3d.inference.predictor.predict_for_eval(model, "
            "scene_dir), which this installation lacks; run 'pano3d predict' and pass --pred DIR"
        )
    return lambda scene_dir: hook(model, scene_dir)


def _run_protocols(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from pano3d.eval import protocols as P
    from pano3d.eval.dataset_io import (
        PREDICTION_FILE,
        list_scenes,
        prediction_from_arrays,
        read_prediction,
        read_scene,
    )
    from pano3d.eval.report import build_report, format_table
    from pano3d.eval.scene import select_frames

    if args.data is None or (args.pred is None) == (args.model is None):
        raise UserError("'pano3d eval' needs --data DIR and exactly one of --pred DIR or --model M")
    if args.frame_count < 1:
        raise UserError("--frame-count must be >= 1")
    protocols = ("unite", "iggt", "pq") if args.protocol == "all" else (args.protocol,)
    shard = _parse_shard(args.shard)  # check every argument before reading any file
    scenes = list_scenes(args.data)
    if shard:
        scenes = scenes[shard[0] :: shard[1]]
    model_predict = _model_predictions(args.model) if args.model else None
    unite_opts = P.UniteOptions(min_region_size=args.min_region_size)
    depth_opts, pq_opts = _reference_options(args)
    iggt_opts = P.IggtOptions(
        voxel_size=args.voxel_size, min_confidence=args.min_confidence, align=not args.no_align, **depth_opts
    )
    classes = None
    scene_stats: dict[str, dict] = {}
    for scene_dir in tqdm(scenes, desc="eval", unit="scene", disable=args.quiet, file=sys.stderr):
        gt = read_scene(scene_dir, args.classes)
        scene_classes = {
            "ids": list(gt.class_ids),
            "names": list(gt.class_names),
            "thing_ids": list(gt.thing_ids),
        }
        if classes is None:
            classes = scene_classes
        elif classes != scene_classes:
            raise UserError(f"scene {gt.name} uses other classes than the first scene; pass --classes")
        if model_predict is not None:
            pred, frames = prediction_from_arrays(model_predict(scene_dir), gt, f"model output for {gt.name}")
        else:
            pred, frames = read_prediction(args.pred / gt.name / PREDICTION_FILE, gt)
        keep = select_frames(len(frames), args.frames, args.frame_count)
        gt_sub, pred_sub = gt.subset(np.asarray(frames)[keep]), pred.subset(keep)
        stats = {}
        for protocol in protocols:
            try:
                if protocol == "unite":
                    stats["unite"] = P.unite_scene(gt_sub, pred_sub, unite_opts)
                elif protocol == "iggt":
                    stats["iggt"] = P.iggt_scene(gt_sub, pred_sub, iggt_opts)
                else:
                    stats["pq"] = P.pq_scene(gt_sub, pred_sub, pq_opts)
            except ValueError as exc:
                raise UserError(f"scene {gt.name}, protocol {protocol}: {exc}") from None
        scene_stats[gt.name] = stats
    options = {"frames": args.frames, "frame_count": args.frame_count}
    options.update(unite=vars(unite_opts), iggt=vars(iggt_opts), pq=vars(pq_opts))
    report = build_report(scene_stats, protocols, classes or {}, options)
    if shard:
        report["shard"] = {"index": shard[0], "count": shard[1]}
    return _emit(report, format_table(report), args)


def _run_merge(args: argparse.Namespace) -> int:
    from pano3d.eval.report import format_table, merge_reports

    if args.output is None:
        raise UserError("--merge needs -o OUT.json")
    report = merge_reports(args.merge)
    return _emit(report, format_table(report), args)


def run(args: argparse.Namespace) -> int:
    if args.mode in DROP_IN_MODES:
        return _run_drop_in(args)
    if args.merge:
        return _run_merge(args)
    return _run_protocols(args)


def main_eval(argv: list[str]) -> int:
    """Run `pano3d eval` with these arguments from Python (used by `pano3d demo`)."""
    parser = argparse.ArgumentParser(prog="pano3d eval")
    add_arguments(parser)
    return run(parser.parse_args(argv))
