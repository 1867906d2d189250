"""`pano3d predict INPUT... -o OUT`: reconstruct and segment photos, a folder or a video."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pano3d.errors import UserError

HELP = "reconstruct and segment images, a folder or a video into OUT/ (point cloud, labels, viewer)"
DEFAULT_MODEL = "pano3d-synth-small"


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default=DEFAULT_MODEL, help=f"model folder or name (default {DEFAULT_MODEL})"
    )
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    parser.add_argument(
        "--dtype",
        "--precision",
        dest="dtype",
        choices=("auto", "fp32", "bf16", "int8"),
        default="auto",
        help="precision (default auto: the fastest within its error bound, measured once per machine)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", help="image files, folders of images, or videos")
    parser.add_argument("-o", "--output", required=True, help="output folder (replaced atomically)")
    add_model_arguments(parser)
    parser.add_argument("--classes", help="scannet20 | scannet200 | scannetpp | synth | FILE.txt")
    parser.add_argument("--keyframes", type=int, default=20, help="memory keyframes (online backbone)")
    parser.add_argument("--render-chunk", type=int, default=8, help="frames rendered per call")
    parser.add_argument("--resolution", type=int, help="online backbone input size (224, 512, ...)")
    parser.add_argument("--max-pixels", type=int, default=255_000, help="all-to-all pixel budget per frame")
    parser.add_argument("--max-frames", type=int, help="use at most this many frames")
    parser.add_argument("--every", type=int, default=1, help="keep every k-th image / video frame")
    parser.add_argument("--fps", type=float, help="resample videos to this many frames per second")
    parser.add_argument(
        "--min-confidence",
        type=float,
        help="drop points below this confidence in exports (default: the model's recommendation, else 1.5)",
    )
    parser.add_argument("--object-threshold", type=float, help="minimum class score of an instance")
    parser.add_argument("--mask-threshold", type=float, help="mask probability threshold")
    parser.add_argument("--voxel-size", type=float, help="keep one point per voxel of this size in exports")
    parser.add_argument("--no-colmap", action="store_true", help="skip the COLMAP export")
    parser.add_argument("--no-glb", action="store_true", help="skip the GLB exports")
    parser.add_argument(
        "--stream",
        action="store_true",
        help="online backbone: decode, predict and write frame by frame in flat memory (1000+ frames)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def build_options(args: argparse.Namespace):
    from dataclasses import replace

    from pano3d.inference.postprocess import PostprocessConfig
    from pano3d.inference.predictor import PredictOptions

    post = PostprocessConfig()
    overrides = {
        "min_confidence": args.min_confidence,
        "object_threshold": args.object_threshold,
        "mask_threshold": args.mask_threshold,
    }
    post = replace(post, **{k: v for k, v in overrides.items() if v is not None})
    return PredictOptions(
        keyframes=args.keyframes,
        render_chunk=args.render_chunk,
        resolution=args.resolution,
        max_pixels=args.max_pixels,
        device=args.device,
        precision=args.dtype,
        classes=args.classes,
        progress=not args.quiet,
        postprocess=post,
    )


def load_model(name: str, device: str):
    from pano3d.model import Pano3D

    check_device(device)
    return Pano3D.from_pretrained(name, device=device)


def check_device(device: str) -> None:
    """UserError unless `device` is cpu, an available cuda device or mps."""
    import torch

    try:
        parsed = torch.device(device)
    except RuntimeError as exc:
        raise UserError(f"--device {device!r} is not a valid torch device: {exc}") from None
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise UserError(f"--device {device}: no CUDA device is available here; use --device cpu")
        if parsed.index is not None and parsed.index >= count:
            raise UserError(f"--device {device}: only {count} CUDA device(s) (cuda:0 .. cuda:{count - 1})")
    elif parsed.type == "mps":
        if not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
            raise UserError(f"--device {device}: MPS is not available here; use --device cpu")
    elif parsed.type != "cpu":
        raise UserError(f"--device {device!r}: allowed devices are cpu, cuda[:i] and mps")


def print_summary(prediction, out: Path, seconds: float) -> None:
    things = sum(1 for s in prediction.segments if s.is_thing)
    kept = int((prediction.confidence >= prediction.min_confidence).sum())
    rows = [
        ("frames", f"{prediction.num_frames} at {prediction.images.shape[2]}x{prediction.images.shape[1]}"),
        ("points", f"{kept:,} (confidence >= {prediction.min_confidence:g})"),
        ("segments", f"{len(prediction.segments)} ({things} instances)"),
        ("time", f"{seconds:.1f} s"),
        ("output", str(out)),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        sys.stdout.write(f"{key:<{width}}  {value}\n")


def run(args: argparse.Namespace) -> int:
    from pano3d.inference.inputs import collect_inputs
    from pano3d.inference.predictor import Predictor
    from pano3d.utils.atomic import check_replaceable_dir

    start = time.perf_counter()
    check_replaceable_dir(
        args.output, ("predictions.npz",), "a pano3d predict output", keep=tuple(args.inputs)
    )
    options = build_options(args)
    if args.stream:
        return _run_streaming(args, options, start)
    frames = collect_inputs(args.inputs, every=args.every, fps=args.fps, max_frames=args.max_frames)
    model = load_model(args.model, args.device)
    from pano3d.export.writer import ExportOptions

    export = ExportOptions(voxel_size=args.voxel_size, colmap=not args.no_colmap, glb=not args.no_glb)
    export.validate()
    prediction = Predictor(model, options).predict(frames)
    out = prediction.save(args.output, export)
    print_summary(prediction, Path(out), time.perf_counter() - start)
    return 0


def _run_streaming(args: argparse.Namespace, options, start: float) -> int:
    from pano3d.inference.inputs import list_image_files
    from pano3d.inference.streaming import FrameFiles, StreamingOptions, stream_predict

    paths = list_image_files(args.inputs, every=args.every)
    if args.max_frames is not None:
        paths = paths[: args.max_frames]
    model = load_model(args.model, args.device)
    if model.config.backbone != "online":
        raise UserError("--stream needs a model with the online backbone (this one is all-to-all)")
    streaming = StreamingOptions.from_predict_options(options)
    summary = stream_predict(model, FrameFiles(paths), args.output, streaming)
    sys.stdout.write(
        f"frames    {summary.num_frames} (streamed, {len(summary.keyframes)} keyframes)\n"
        f"points    {summary.num_points:,}\n"
        f"time      {time.perf_counter() - start:.1f} s\n"
        f"output    {summary.out_dir}\n"
    )
    return 0
