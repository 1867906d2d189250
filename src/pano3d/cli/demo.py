"""`pano3d demo` (not yet available)."""

from __future__ import annotations

import argparse

from pano3d.errors import UserError

HELP = "demo (not yet available in this version)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise UserError("'pano3d demo' is not yet available in this version")
