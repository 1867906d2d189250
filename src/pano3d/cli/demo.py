"""`pano3d demo [-o OUT]`: the whole system on a held-out procedural scene, offline, on CPU.

1. generates a scene with a seed that no training run used (procedural room, exact ground truth);
2. runs the full prediction (reconstruction + panoptic segmentation) with the model;
3. writes every output and the viewer;
4. evaluates against the scene's ground truth (UNITE mesh, IGGT voxel and PQ protocols) and
   prints the metrics.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pano3d.cli.checks import at_least
from pano3d.cli.predict import DEFAULT_MODEL, add_model_arguments
from pano3d.errors import UserError

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "run the embedded default model on a held-out procedural scene and print its metrics"
# scene seeds of the demo: scene_seed(DEMO_SEED_BASE, i); training recipes use bases 0 (train)
# and 1_000_003 (validation), and the held-out evaluation uses 2_000_029.
DEMO_SEED_BASE = 3_000_017


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", default="pano3d_demo", help="output folder (default ./pano3d_demo)")
    add_model_arguments(parser)  # --model, --device, --precision: as `pano3d predict`
    parser.add_argument(
        "--scene", type=at_least(0), default=0, help="which held-out demo scene, >= 0 (default 0)"
    )
    parser.add_argument(
        "--frames", type=at_least(2), default=24, help="frames of the demo scene, >= 2 (default 24)"
    )
    parser.add_argument("--size", default=None, help="render size WxH (default: the model's resolution)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _load_model(name: str, device: str):
    from pano3d.model import Pano3D
    from pano3d.model.io import available_model_names

    if name == DEFAULT_MODEL and DEFAULT_MODEL not in available_model_names() and not Path(name).exists():
        raise UserError(
            f"the embedded default model '{DEFAULT_MODEL}' is not available in this installation; "
            "pass --model FOLDER (a model trained with configs/synth_small_stage2.yaml)"
        )
    return Pano3D.from_pretrained(name, device=device)


def run(args: argparse.Namespace) -> int:
    from pano3d.utils.atomic import check_replaceable_dir

    start = time.perf_counter()
    check_replaceable_dir(args.output, ("metrics.json",), "a pano3d demo output")  # before torch
    from pano3d.cli.predict import check_device
    from pano3d.data.synth.generate import generate_scene, parse_size, scene_seed
    from pano3d.data.synth.writer import write_scene
    from pano3d.eval.report import write_json
    from pano3d.eval.run import EvalRun, evaluate_dataset
    from pano3d.export.writer import write_outputs
    from pano3d.inference.inputs import InputFrames
    from pano3d.inference.predictor import PredictOptions, Predictor
    from pano3d.utils.atomic import atomic_dir

    check_device(args.device)
    model = _load_model(args.model, args.device)
    side = model.default_resolution
    size = parse_size(args.size) if args.size else (side, side)
    seed = scene_seed(DEMO_SEED_BASE, args.scene)
    say = (lambda msg: None) if args.quiet else (lambda msg: sys.stdout.write(msg + "\n"))
    size_text = f"{size[0]}x{size[1]}"
    say(f"[1/4] generating held-out scene {args.scene} (seed {seed}, {args.frames} frames at {size_text})")
    scene = generate_scene(seed, frames=args.frames, size=size, name=f"demo_{args.scene:04d}")
    out = Path(args.output)
    with atomic_dir(out) as tmp:
        write_scene(scene, tmp / "scene" / scene.name)
        say(f"[2/4] predicting with {args.model} on {args.device}")
        options = PredictOptions(device=args.device, precision=args.precision, progress=not args.quiet)
        frames = InputFrames(list(scene.images), [str(i) for i in range(len(scene.images))])
        prediction = Predictor(model, options).predict(frames)
        say("[3/4] writing the point cloud, label maps, COLMAP model, GLB files and viewer")
        write_outputs(prediction, tmp / "prediction" / scene.name)
        say("[4/4] evaluating against the scene's ground truth")
        report = evaluate_dataset(EvalRun(data=tmp / "scene", pred=tmp / "prediction", progress=False))
        write_json(tmp / "metrics.json", report)
    _print_summary(out, scene.name, time.perf_counter() - start)
    return 0


def _print_summary(out: Path, scene: str, seconds: float) -> None:
    import json

    report = json.loads((out / "metrics.json").read_text())
    agg = report.get("aggregate", {})
    unite, iggt, pq = agg.get("unite", {}), agg.get("iggt", {}), agg.get("pq", {})
    # one unit for every row, the one `pano3d eval` prints: percent. IoU / AP / PQ are stored as
    # fractions; AbsRel (100 x mean |d - d*| / d*) is stored in percent already (IGGT's convention)
    rows = [
        ("2D mIoU", _scaled(iggt.get("miou2d"), 100), "%"),
        ("mesh mIoU3D (UNITE)", _scaled(unite.get("miou3d"), 100), "%"),
        ("class-agnostic AP50 (UNITE)", _scaled(unite.get("instance_agnostic", {}).get("ap50"), 100), "%"),
        ("per-view depth AbsRel", _scaled(iggt.get("depth_abs_rel"), 1), "%"),
        ("voxel mIoU3D (IGGT)", _scaled(iggt.get("miou3d_voxel"), 100), "%"),
        ("PQ", _scaled(pq.get("pq"), 100), "%"),
    ]
    sys.stdout.write(f"\nmetrics on held-out scene {scene}:\n")
    for name, value, unit in rows:
        text = "n/a" if value is None else f"{value:.1f} {unit}"
        sys.stdout.write(f"  {name:<30}{text:>10}\n")
    sys.stdout.write(
        f"\noutputs: {out}/prediction/{scene}/ (open viewer.html in a browser)\n"
        f"metrics: {out}/metrics.json   time: {seconds:.1f} s\n"
    )


def _scaled(value, factor: float):
    return None if value is None else float(value) * factor
