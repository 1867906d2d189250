"""`pano3d query` (not yet available)."""

from __future__ import annotations

import argparse

from pano3d.errors import UserError

HELP = "query (not yet available in this version)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise UserError("'pano3d query' is not yet available in this version")
