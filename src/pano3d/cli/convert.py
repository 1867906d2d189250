"""`pano3d convert` (not yet available)."""

from __future__ import annotations

import argparse

from pano3d.errors import UserError

HELP = "convert (not yet available in this version)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise UserError("'pano3d convert' is not yet available in this version")
