"""`pano3d eval`: benchmark protocols on prediction files, the ScanNet benchmark drop-in, shard merging.

    pano3d eval --data DIR (--pred DIR | --model M) [--protocol unite|iggt|pq|cameras|all] [-o metrics.json]
                [--oracle cameras|depth|geometry] [--shard I/N] [--classes NAME|FILE]
                [--frames all|linspace|uniform200_first20]
                [--device D] [--precision fp32|bf16|int8|auto] [--resolution R] [--max-pixels P] [--crop]
                [--refine [--refine-matcher sift|xfeat|auto]]
    pano3d eval --merge SHARD.json [SHARD.json ...] -o OUT.json
    pano3d eval scannet-instance --gt DIR --pred DIR [--class-agnostic] [--classes scannet200] [-o FILE.json]
    pano3d eval scannet-semantic --gt DIR --pred DIR [--classes scannet200] [-o FILE.json]
Formats and definitions: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pano3d.cli.checks import existing_all
from pano3d.errors import UserError

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "evaluate predictions (UNITE / IGGT / PQ / camera protocols, ScanNet benchmark drop-in, shard merge)"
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
    _add_model_run_arguments(parser)
    parser.add_argument("--gt", type=Path, help="official GT folder (scannet-instance / scannet-semantic)")
    parser.add_argument("--class-agnostic", action="store_true", help="scannet-instance: class-agnostic AP")
    parser.add_argument(
        "--protocol",
        choices=("unite", "iggt", "pq", "cameras", "all"),
        default="all",
        help="unite: mesh mIoU3D / mAcc3D and instance AP; iggt: per-view and multi-view depth, 2D "
        "mIoU, matched-instance and voxel mIoU3D, confidence AUROC; pq: panoptic quality; cameras: "
        "RRA / RTA / AUC@30 over frame pairs, ATE, focal error; all (default). Printed values are "
        "percentages (docs/evaluation.md)",
    )
    parser.add_argument(
        "--oracle",
        choices=("cameras", "depth", "geometry"),
        help="replace the predicted cameras, depth or both by GT before lifting (docs/evaluation.md)",
    )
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
    parser.add_argument(
        "--unite-lift",
        choices=("gt", "predicted"),
        default="gt",
        help="UNITE: lift with GT depth and poses (UNITE) or the aligned predicted points",
    )
    parser.add_argument("--voxel-size", type=float, default=0.1, help="IGGT voxel size [m]")
    parser.add_argument(
        "--min-confidence", type=float, default=None, help="IGGT: drop predicted points below"
    )
    parser.add_argument("--no-align", action="store_true", help="IGGT: skip the Sim(3) alignment")
    add_reference_arguments(parser)
    parser.add_argument("-o", "--output", type=Path, help="write the results as JSON")
    parser.add_argument("--quiet", action="store_true", help="no table and no progress bar")


def _add_model_run_arguments(parser: argparse.ArgumentParser) -> None:
    """--device, --precision (default fp32), the resolution options and --refine, as `pano3d
    predict` has them."""
    from pano3d.cli.predict import add_refine_arguments, add_resolution_arguments, add_runtime_arguments

    add_runtime_arguments(parser, precision_default="fp32")
    add_resolution_arguments(parser)
    add_refine_arguments(parser)


_MODEL_ONLY = {"device": "--device", "precision": "--precision", "resolution": "--resolution",
               "max_pixels": "--max-pixels", "crop": "--crop", "refine": "--refine",
               "refine_matcher": "--refine-matcher", "cameras": "--cameras"}  # fmt: skip


def _refuse_model_options(args: argparse.Namespace) -> None:
    """The runtime options only mean something with --model: refuse them with --pred."""
    defaults = argparse.ArgumentParser()
    _add_model_run_arguments(defaults)
    base = defaults.parse_args([])
    given = [flag for key, flag in _MODEL_ONLY.items() if getattr(args, key) != getattr(base, key)]
    if given:
        raise UserError(f"{', '.join(given)} apply to --model only (--pred files are already predicted)")


def _model_predictions(args: argparse.Namespace):
    from pano3d.cli.predict import check_device, refine_options, runtime_options
    from pano3d.eval.run import ModelPredictions
    from pano3d.inference.predictor import PredictOptions

    check_device(args.device)
    options = PredictOptions(
        progress=False,
        **runtime_options(args),
        cameras=args.cameras,
        refine=args.refine,
        refine_options=refine_options(args),
    )
    options.validate()
    if args.refine:
        from pano3d.refine import check_refinable

        check_refinable(2, options.refine_options)  # an uninstalled matcher: before the model loads
    return ModelPredictions(args.model, options)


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


UNITS = (
    "values in % (IoU, accuracy, AP, PQ / SQ / RQ, AUROC: 100 x the fraction; depth_abs_rel / "
    "mvd_abs_rel: 100 x mean |d - d*| / d*; inlier / delta: % of pixels)"
)


def _emit(data: dict, table: str, args: argparse.Namespace, units: bool = False) -> int:
    from pano3d.eval.report import write_json

    if not args.quiet:
        print((UNITS + "\n" if units else "") + table)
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


def _run_protocols(args: argparse.Namespace) -> int:
    if args.data is None or (args.pred is None) == (args.model is None):
        raise UserError("'pano3d eval' needs --data DIR and exactly one of --pred DIR or --model M")
    existing_all([args.data] + ([args.pred] if args.pred is not None else []), "folder")  # before torch
    if args.pred is not None:
        _refuse_model_options(args)
    from pano3d.eval import protocols as P
    from pano3d.eval.report import format_table
    from pano3d.eval.run import PROTOCOLS, EvalRun, evaluate_dataset

    depth_opts, pq_opts = _reference_options(args)
    run = EvalRun(
        data=args.data,
        pred=args.pred,
        predict=_model_predictions(args) if args.model else None,
        protocols=PROTOCOLS if args.protocol == "all" else (args.protocol,),
        classes=args.classes,
        frames=args.frames,
        frame_count=args.frame_count,
        shard=_parse_shard(args.shard),
        unite=P.UniteOptions(min_region_size=args.min_region_size, lift=args.unite_lift),
        iggt=P.IggtOptions(
            voxel_size=args.voxel_size, min_confidence=args.min_confidence, align=not args.no_align,
            **depth_opts,
        ),
        pq=pq_opts,
        oracle=args.oracle,
        require_cameras=args.protocol == "cameras",
        progress=not args.quiet,
    )
    run.validate()  # every argument is checked before any file is read
    report = evaluate_dataset(run)
    return _emit(report, format_table(report), args, units=True)


def _run_merge(args: argparse.Namespace) -> int:
    from pano3d.eval.report import format_table, merge_reports

    if args.output is None:
        raise UserError("--merge needs -o OUT.json")
    report = merge_reports(args.merge)
    return _emit(report, format_table(report), args, units=True)


def run(args: argparse.Namespace) -> int:
    if args.mode in DROP_IN_MODES:
        return _run_drop_in(args)
    if args.merge:
        return _run_merge(args)
    return _run_protocols(args)
