"""`pano3d convert {must3r,pi3,panst3r} SRC OUT`: official checkpoint -> pano3d model folder.

panst3r also takes `--dinov2 HF_DIR` (DINOv2 config, and weights if the checkpoint lacks them),
`--text-encoder HF_DIR` and `--classes SET` (class embeddings stored in the folder).

OUT/ gets config.json + model.safetensors, written atomically (the folder appears complete or not
at all). Checkpoints are read without executing code: anything but tensors and plain data in a
pickle is refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "convert an official MUSt3R, Pi3 or PanSt3R checkpoint into a pano3d model folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "architecture", choices=("must3r", "pi3", "panst3r"), help="which official model SRC holds"
    )
    parser.add_argument(
        "src", type=Path, help="official checkpoint (MUSt3R .pth; Pi3 as its converter accepts)"
    )
    parser.add_argument("out", type=Path, help="output model folder (replaced atomically if it exists)")
    parser.add_argument(
        "--dinov2",
        type=Path,
        default=None,
        help="panst3r only: local Hugging Face DINOv2 folder (config.json; model.safetensors when the "
        "checkpoint holds no DINOv2 weights); default: the dinov2-large architecture",
    )
    parser.add_argument(
        "--text-encoder",
        type=Path,
        default=None,
        help="panst3r only: local Hugging Face folder of the checkpoint's text model (e.g. "
        "google/siglip-base-patch16-224) to precompute the class embeddings",
    )
    parser.add_argument(
        "--classes",
        default=None,
        help="panst3r only: class set name or class file to embed "
        "(default scannetpp100; needs --text-encoder)",
    )
    parser.add_argument(
        "--memory-mode",
        choices=("kv", "norm_y", "raw"),
        default=None,
        help="must3r only: how the memory is cached (same outputs; kv is the fastest); "
        "default: as in the checkpoint",
    )


def run(args: argparse.Namespace) -> int:
    from pano3d.cli.checks import existing
    from pano3d.errors import UserError

    panst3r_only = [
        flag for flag, value in (("--dinov2", args.dinov2), ("--text-encoder", args.text_encoder),
                                 ("--classes", args.classes)) if value is not None
    ]  # fmt: skip
    if args.architecture != "panst3r" and panst3r_only:
        raise UserError(f"{', '.join(panst3r_only)} apply to 'panst3r' only")
    if args.architecture != "must3r" and args.memory_mode is not None:
        raise UserError("--memory-mode applies to 'must3r' only")
    existing(args.src, "checkpoint")  # arguments, then paths, then torch (start-up time)
    for flag, folder in (("--dinov2", args.dinov2), ("--text-encoder", args.text_encoder)):
        if folder is not None:
            existing(folder, flag)
    if args.architecture == "panst3r":
        from pano3d.convert.panst3r import LICENCE, convert_panst3r

        convert_panst3r(args.src, args.out, args.dinov2, args.text_encoder, args.classes)
        print(f"note: {LICENCE}")
    elif args.architecture == "must3r":
        from pano3d.convert.must3r import convert_must3r

        convert_must3r(args.src, args.out, memory_mode=args.memory_mode)
    else:
        try:
            from pano3d.convert.pi3 import convert_pi3
        except ModuleNotFoundError as exc:
            if exc.name != "pano3d.convert.pi3":
                raise
            raise UserError("Pi3 conversion is not available in this version of pano3d") from None
        convert_pi3(args.src, args.out)
    print(f"wrote {args.out}")
    return 0
