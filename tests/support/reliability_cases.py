"""Shared pieces of the CLI bad-input corpus (tests/test_reliability_cli_<verb>.py).

Each case builds its bad input in a fresh folder and names the output it must leave untouched; the
output is snapshotted (every file and its bytes) before and after the run. The CLI runs in-process
(`pano3d.cli.main.main`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from support.reliability_support import assert_user_error, folder_entries, run_cli, snapshot, write_image

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@dataclass
class Env:
    model: Path  # tiny online model folder
    model_a2a: Path  # tiny all-to-all model folder
    images: Path  # folder of 3 good 64x48 frames
    frames: np.ndarray  # (F, 48, 64, 3) uint8


def make_env(root: Path) -> Env:
    """Two tiny random models (online, all-to-all) and 3 procedural frames under `root`."""
    import torch

    from pano3d.data.synth.generate import generate_scene
    from pano3d.model import Pano3D
    from pano3d.model.config import pano3d_preset

    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny")).save_pretrained(root / "model")
    Pano3D(pano3d_preset("tiny_all_to_all")).save_pretrained(root / "model_a2a")
    frames = generate_scene(3, frames=6, size=(64, 48)).images
    for i, frame in enumerate(frames[:3]):
        write_image(root / "images" / f"{i}.png", frame)
    return Env(root / "model", root / "model_a2a", root / "images", frames)


def predict_argv(inputs, out, model, *extra) -> list:
    inputs = inputs if isinstance(inputs, list) else [inputs]
    return ["predict", *inputs, "-o", out, "--model", model, "--resolution", "64", "--quiet", *extra]


class Cases:
    """A verb's corpus. Each case: (tmp, env) -> (argv, output path that must stay untouched, words the
    message must contain). `needs_fix`: cases that document a bug still to fix (xfail, strict)."""

    def __init__(self, needs_fix: dict[str, str] | None = None) -> None:
        self.cases: dict[str, Callable] = {}
        self.needs_fix = needs_fix or {}

    def case(self, name: str):
        def register(fn):
            self.cases[name] = fn
            return fn

        return register

    def params(self) -> list:
        return [
            pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=self.needs_fix[n]))
            if n in self.needs_fix
            else n
            for n in sorted(self.cases)
        ]

    def check(self, name: str, tmp_path: Path, env: Env, capsys) -> None:
        """Exit code 2, one line on stderr, the watched output unchanged, nothing left behind."""
        argv, watched, fragments = self.cases[name](tmp_path, env)
        before = snapshot(watched)
        entries_before = folder_entries(tmp_path)
        code, _, err = run_cli(argv, capsys)
        assert_user_error(code, err, *fragments)
        assert snapshot(watched) == before, f"{watched} changed"
        leftovers = set(folder_entries(tmp_path)) - set(entries_before)
        assert not leftovers, f"left behind: {sorted(leftovers)}"
