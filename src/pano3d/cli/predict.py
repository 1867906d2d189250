"""`pano3d predict INPUT... -o OUT`: reconstruct and segment photos, a folder or a video."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pano3d.errors import UserError

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "reconstruct and segment images, a folder or a video into OUT/ (point cloud, labels, viewer)"
DEFAULT_MODEL = "pano3d-synth-small"


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default=DEFAULT_MODEL, help=f"model folder or name (default {DEFAULT_MODEL})"
    )
    add_runtime_arguments(parser)


PRECISION_HELP = {
    "auto": "arithmetic (default auto = fp32 with this machine's fastest fp32 linear kernel, timed "
    "once per model and resolution, same outputs; bf16 autocast and int8 linears (CPU) are "
    "opt-ins that change the outputs slightly); --dtype is an alias",
    "fp32": "arithmetic (default fp32, the same numbers on every machine; auto: fp32 with this "
    "machine's fastest fp32 linear kernel; bf16 autocast and int8 linears (CPU) change the outputs "
    "slightly); --dtype is an alias",
}


def add_runtime_arguments(parser: argparse.ArgumentParser, precision_default: str = "auto") -> None:
    """--device and --precision (also `pano3d eval --model`, whose default precision is fp32)."""
    parser.add_argument(
        "--device", default="cpu", help="torch device: cpu, cuda, cuda:<i> or mps (default cpu)"
    )
    parser.add_argument(
        "--precision",
        "--dtype",
        dest="precision",
        choices=("auto", "fp32", "bf16", "int8"),
        default=precision_default,
        help=PRECISION_HELP[precision_default],
    )


def add_resolution_arguments(parser: argparse.ArgumentParser) -> None:
    """The input-size options of a prediction (also `pano3d eval --model`)."""
    parser.add_argument("--resolution", type=int, help="online backbone input size (224, 512, ...)")
    parser.add_argument("--max-pixels", type=int, default=255_000, help="all-to-all pixel budget per frame")
    parser.add_argument(
        "--crop",
        action="store_true",
        help="centre-crop frames (online backbone: to a square) instead of resizing them whole",
    )


def runtime_options(args: argparse.Namespace) -> dict:
    """`PredictOptions` fields set by `add_runtime_arguments` and `add_resolution_arguments`."""
    return {"device": args.device, "precision": args.precision, "resolution": args.resolution,
            "max_pixels": args.max_pixels, "crop": args.crop}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", help="image files, folders of images, or videos")
    parser.add_argument("-o", "--output", required=True, help="output folder (replaced atomically)")
    add_model_arguments(parser)
    parser.add_argument("--classes", help="scannet20 | scannet200 | scannetpp | synth | FILE.txt")
    parser.add_argument("--keyframes", type=int, default=20, help="memory keyframes (online backbone)")
    parser.add_argument("--render-chunk", type=int, default=8, help="frames rendered per call")
    add_resolution_arguments(parser)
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
    parser.add_argument(
        "--frame-points",
        type=int,
        help="--stream: write at most this many points of each frame to points.ply (default: all kept "
        "points; the frame files keep every pixel)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier output even if it holds files pano3d did not write (query/, notes)",
    )
    add_refine_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_refine_arguments(parser: argparse.ArgumentParser) -> None:
    """--cameras, --refine and --refine-matcher (`refine_options` reads the last two), for predict
    and eval --model."""
    parser.add_argument(
        "--cameras",
        choices=("auto", "pointmaps", "matches"),  # = options.CAMERA_CHOICES (literal: a light CLI import)
        default="auto",
        help="where the cameras come from: the model's global pointmaps, image matches on its per-view "
        "depth (docs/architecture.md), or auto (the model folder's recommendation; shipped model: matches)",
    )
    parser.add_argument(
        "--refine",
        action="store_true",
        help="bundle-adjust the cameras on image matches and re-fuse the cloud on them (with --stream: "
        "the keyframes, every frame moved by them; docs/refine.md)",
    )
    parser.add_argument(
        "--refine-matcher",
        choices=("sift", "xfeat", "auto"),
        default="sift",
        help="--refine's matcher: COLMAP's SIFT (default) or XFeat + LighterGlue (pano3d[refine])",
    )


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
        classes=args.classes,
        progress=not args.quiet,
        postprocess=post,
        **runtime_options(args),
        cameras=args.cameras,
        refine=args.refine,
        refine_options=refine_options(args),
    )


def refine_options(args: argparse.Namespace):
    """The `RefineOptions` of `add_refine_arguments`, or None without --refine."""
    if not args.refine:
        return None
    from pano3d.refine import RefineOptions

    return RefineOptions(matcher=args.refine_matcher)


def load_model(name: str, device: str):
    """A Pano3D model, or a PanSt3R one for a folder written by `pano3d convert panst3r`."""
    from pano3d.inference.loading import load_model as load_any

    check_device(device)
    return load_any(name, device)


def geometry_only_note(model, name: str) -> None:
    """A backbone-only folder has no trained segmentation head: the library keeps no segments (and
    refuses --classes); say so."""
    if getattr(model, "geometry_only", False):
        sys.stderr.write(f"note: {name} holds only a backbone: it predicts geometry only (no segments)\n")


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


def check_some_points_kept(prediction) -> None:
    """UserError (exit 2, nothing written) when the confidence threshold removes every point."""
    import numpy as np

    if not prediction.kept().any():
        finite = prediction.confidence[np.isfinite(prediction.confidence)]
        top = float(finite.max()) if finite.size else float("nan")
        raise UserError(
            f"--min-confidence {prediction.min_confidence:g} removes every point (the most confident "
            f"has {top:.4g}); nothing was written: lower --min-confidence"
        )


def _console_note(note: str) -> bool:
    """The notes a user must see on the console: resizing, cropping, dropped points, the refinement and
    where the cameras came from (when not the model's pointmaps by default)."""
    words = ("resized", "crop", "stretched", "dropped", "disagreed", "refine:", "cameras")
    return any(word in note for word in words)


def print_summary(prediction, out: Path, seconds: float) -> None:
    things = sum(1 for s in prediction.segments if s.is_thing)
    kept = int(prediction.kept().sum())
    rows = [
        ("frames", f"{prediction.num_frames} at {prediction.images.shape[2]}x{prediction.images.shape[1]}"),
        ("points", f"{kept:,} (confidence >= {prediction.min_confidence:g})"),
        ("segments", f"{len(prediction.segments)} ({things} instances)"),
        ("time", f"{seconds:.1f} s"),
        ("output", str(out)),
    ]
    rows += [("note", note) for note in prediction.notes if _console_note(note)]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        sys.stdout.write(f"{key:<{width}}  {value}\n")


def run(args: argparse.Namespace) -> int:
    from pano3d.cli.checks import existing_all

    start = time.perf_counter()
    existing_all(args.inputs, "input")  # before torch is imported (start-up time)
    from pano3d.export.writer import OUTPUT_NAMES
    from pano3d.inference.inputs import collect_inputs
    from pano3d.utils.atomic import check_replaceable_dir

    check_replaceable_dir(
        args.output,
        ("predictions.npz", "meta.json"),
        "a pano3d predict output",
        keep=tuple(args.inputs),
        ours=OUTPUT_NAMES,
        overwrite=args.overwrite,
    )
    options = build_options(args)
    if args.stream:
        return _run_streaming(args, options, start)
    frames = collect_inputs(args.inputs, every=args.every, fps=args.fps, max_frames=args.max_frames)
    if args.refine:
        from pano3d.refine import check_refinable

        check_refinable(len(frames.images), options.refine_options)
    model = load_model(args.model, args.device)
    geometry_only_note(model, args.model)
    from pano3d.export.writer import ExportOptions, write_outputs

    export = ExportOptions(
        voxel_size=args.voxel_size, colmap=not args.no_colmap, glb=not args.no_glb, overwrite=args.overwrite
    )
    export.validate()
    from pano3d.inference.loading import predict_frames

    prediction = predict_frames(model, frames, options)
    check_some_points_kept(prediction)
    warn_if_kept(prediction.refinement)
    out = write_outputs(prediction, args.output, export)
    print_summary(prediction, Path(out), time.perf_counter() - start)
    return 0


def warn_if_kept(refinement: dict | None) -> None:
    """A `warning:` line on stderr when --refine kept the model's cameras (the outputs are written)."""
    if refinement is not None and refinement.get("status") != "refined":
        from pano3d.refine import RefineReport

        sys.stderr.write(
            f"warning: --refine {RefineReport.from_dict(refinement).summary().removeprefix('refine: ')}\n"
        )


def _stream_source(args: argparse.Namespace):
    """(frames, keyframe images or None): image files, or one video decoded lazily."""
    from pano3d.inference.inputs import VIDEO_SUFFIXES, list_image_files
    from pano3d.inference.stream_sources import VideoFrames
    from pano3d.inference.streaming import FrameFiles

    videos = [p for p in args.inputs if Path(p).suffix.lower() in VIDEO_SUFFIXES]
    if not videos:
        paths = list_image_files(args.inputs, every=args.every)
        return FrameFiles(paths[: args.max_frames] if args.max_frames is not None else paths)
    if len(args.inputs) > 1:
        raise UserError("--stream takes one video, or image files / folders, not both")
    return VideoFrames(videos[0], every=args.every, fps=args.fps, max_frames=args.max_frames)


def _run_streaming(args: argparse.Namespace, options, start: float) -> int:
    from tqdm import tqdm

    from pano3d.inference.options import StreamOptions
    from pano3d.inference.streaming import predict_stream_to_folder

    frames = _stream_source(args)
    model = load_model(args.model, args.device)
    geometry_only_note(model, args.model)
    total = len(frames)  # a video is decoded once to count its frames
    if total == 0:
        raise UserError("no frames to predict on")
    bar = tqdm(total=total, desc="stream", unit="frame", disable=args.quiet, file=sys.stderr)
    stream = StreamOptions(
        predict=options,
        frame_point_budget=args.frame_points,
        overwrite=args.overwrite,
        on_chunk=lambda done, rss: (bar.update(done - bar.n), bar.set_postfix(rss=f"{rss:.0f}MiB")),
    )
    summary = predict_stream_to_folder(model, frames, args.output, stream)
    bar.close()
    meta = summary.meta
    warn_if_kept(meta.refinement)
    rows = [
        ("frames", f"{meta.num_frames} at {meta.size[1]}x{meta.size[0]} (streamed)"),
        ("points", f"{meta.num_points:,} (confidence >= {meta.min_confidence:g})"),
        ("segments", f"{len(summary.sample.segments)}"),
        ("speed", f"{meta.frames_per_second:.2f} frames/s end to end (decoding to files written)"),
        ("memory", f"peak RSS {meta.peak_rss_mb:.0f} MiB (whole run, exports included)"),
        ("time", f"{time.perf_counter() - start:.1f} s"),
        ("output", str(summary.out_dir)),
    ]
    rows += [("note", note) for note in meta.notes if _console_note(note) or "decoding stopped" in note]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        sys.stdout.write(f"{key:<{width}}  {value}\n")
    return 0
