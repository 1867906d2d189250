"""`pano3d` command line: one sub-command per verb, each in its own module `pano3d.cli.<verb>`.

Each verb module defines `HELP: str`, `add_arguments(parser)` and `run(args) -> int`.
Exit codes: 0 ok, 2 bad input or usage (one line on stderr), 1 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from pano3d import __version__
from pano3d.errors import UserError

VERBS = ("synth", "train", "predict", "query", "eval", "convert", "demo", "app")


class _Parser(argparse.ArgumentParser):
    """argparse prints usage and exits 2 on bad arguments; we keep exit 2 but print one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # "pano3d VERB: error: ..." like every other bad-input message (docs/reliability.md)
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pano3d", description="3D reconstruction and 3D panoptic segmentation.")
    parser.add_argument("--version", action="version", version=f"pano3d {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    for verb in VERBS:
        module = importlib.import_module(f"pano3d.cli.{verb}")
        p = sub.add_parser(verb, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (its line is written) or --help / --version
        return int(exc.code or 0)
    if not getattr(args, "verb", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except UserError as exc:  # always one line, whatever the message holds
        sys.stderr.write(f"pano3d {args.verb}: error: {_one_line(exc)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"pano3d {args.verb}: interrupted\n")
        return 130
    except Exception as exc:  # internal error: short message, traceback only on request
        if os.environ.get("PANO3D_DEBUG"):
            raise
        sys.stderr.write(
            f"pano3d {args.verb}: internal error: {type(exc).__name__}: {_one_line(exc)} "
            "(set PANO3D_DEBUG=1 for a traceback and please report it)\n"
        )
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
