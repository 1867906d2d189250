"""Checks the CLI runs before importing anything heavy (torch, the model, the exporters), so a
wrong path or value fails in well under a second instead of after the 3-5 s torch import.

The library still checks everything itself; these only move the common mistakes to the front.
This module imports the standard library and `pano3d.errors` only (tests/test_cli_checks.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pano3d.errors import UserError


def existing(path: str | Path, what: str) -> Path:
    """`path` as a Path; UserError "WHAT not found: PATH (no such file or folder)" when nothing
    is there."""
    found = Path(path)
    if not found.exists():
        raise UserError(f"{what} not found: {found} (no such file or folder)")
    return found


def existing_all(paths: list[str] | list[Path], what: str) -> list[Path]:
    return [existing(path, what) for path in paths]


def at_least(minimum: int):
    """An argparse `type`: an integer >= `minimum` (a bad value is a usage error at parse time)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse
