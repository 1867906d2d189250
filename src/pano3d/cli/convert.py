"""`pano3d convert {must3r,pi3} SRC OUT`: official checkpoint -> pano3d model folder.

OUT/ gets config.json + model.safetensors, written atomically (the folder appears complete or not
at all). Checkpoints are read without executing code: anything but tensors and plain data in a
pickle is refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "convert an official MUSt3R or Pi3 checkpoint into a pano3d model folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("architecture", choices=("must3r", "pi3"), help="which official model SRC holds")
    parser.add_argument(
        "src", type=Path, help="official checkpoint (MUSt3R .pth; Pi3 as its converter accepts)"
    )
    parser.add_argument("out", type=Path, help="output model folder (replaced atomically if it exists)")
    parser.add_argument(
        "--memory-mode",
        choices=("kv", "norm_y", "raw"),
        default=None,
        help="must3r only: how the memory is cached (same outputs; kv is the fastest); "
        "default: as in the checkpoint",
    )


def run(args: argparse.Namespace) -> int:
    from pano3d.errors import UserError

    if args.architecture == "must3r":
        from pano3d.convert.must3r import convert_must3r

        convert_must3r(args.src, args.out, memory_mode=args.memory_mode)
    else:
        if args.memory_mode is not None:
            raise UserError("--memory-mode applies to 'must3r' only")
        try:
            from pano3d.convert.pi3 import convert_pi3
        except ModuleNotFoundError as exc:
            if exc.name != "pano3d.convert.pi3":
                raise
            raise UserError("Pi3 conversion is not available in this version of pano3d") from None
        convert_pi3(args.src, args.out)
    print(f"wrote {args.out}")
    return 0
