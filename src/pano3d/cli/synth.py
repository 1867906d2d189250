"""`pano3d synth OUT [--layout scannet|scannetpp|...]`: procedural multi-view panoptic scenes, in pano3d's
ScanNet-like layout or in the official ScanNet / ScanNet++ layouts the real-data readers take."""

from __future__ import annotations

import argparse

from pano3d.cli.checks import at_least

# start-up time: the generator (numpy, trimesh) is imported inside `run`, so `pano3d --help` and
# the other verbs do not pay for it.

# the --layout values (pano3d.data.synth.layouts.LAYOUTS, listed here to keep `--help` fast)
LAYOUT_NAMES = ("pano3d", "scannet", "scannet-25k", "scannetpp", "scannetpp-toolkit", "scannetpp-nerfstudio")
HELP = "generate procedural indoor scenes (RGB, depth, poses, semantic + instance labels, mesh)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output folder; scenes go to OUT/scene_XXXX/")
    parser.add_argument("--scenes", type=at_least(1), default=1, help="number of scenes (default 1)")
    parser.add_argument("--frames", type=at_least(1), default=24, help="frames per scene (default 24)")
    parser.add_argument("--size", default="224x224", help="image size WIDTHxHEIGHT (default 224x224)")
    parser.add_argument(
        "--seed", type=int, default=0, help="dataset seed; scene i uses a seed derived from (seed, i)"
    )
    parser.add_argument("--workers", type=at_least(1), default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--format", choices=("png", "jpg"), default="png", help="colour image format (png = lossless)"
    )
    parser.add_argument("--no-mesh", action="store_true", help="skip the labelled mesh (.ply)")
    parser.add_argument(
        "--layout", choices=LAYOUT_NAMES, default="pano3d",
        help="pano3d (default; docs/data_format.md §1) or an official layout that task.options.real_data "
        "reads: scannet (SensReader + label-filt/, splits, label TSV), scannet-25k, scannetpp (PanSt3R's "
        "preprocessing), scannetpp-toolkit (iPhone), scannetpp-nerfstudio (DSLR); docs/data_format.md §5",
    )
    parser.add_argument(
        "--val-scenes", type=int, default=1, help="official layouts: scenes in the val split (default 1)"
    )
    parser.add_argument(
        "--generator-version", default=None, metavar="V",
        help="scene generator: pano3d-synth-2 (default; consecutive frames turn <= 15 degrees) or "
        "pano3d-synth-1 (the scenes of recipe v2); recorded in every scene's meta.json",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pano3d.data.synth.generate import parse_size
    from pano3d.data.synth.writer import generate_dataset

    names = generate_dataset(
        args.out,
        scenes=args.scenes,
        frames=args.frames,
        size=parse_size(args.size),
        seed=args.seed,
        workers=args.workers,
        image_format=args.format,
        mesh=not args.no_mesh,
        progress=not args.quiet,
        layout=args.layout,
        val_scenes=args.val_scenes,
        **({"version": args.generator_version} if args.generator_version else {}),
    )
    print(f"wrote {len(names)} scene(s) to {args.out}")
    return 0
