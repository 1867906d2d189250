"""Start-up: the CLI checks arguments and paths before importing torch (`pano3d.cli.checks`).

A wrong path or a missing option must fail in well under a second, not after the 3-5 s torch import:
each case runs `pano3d.cli.main.main` in a fresh interpreter and asserts exit code 2, one stderr
line, and that neither torch nor the heavy geometry libraries were imported.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pano3d.cli.checks import at_least, existing
from pano3d.errors import UserError

HEAVY = ("torch", "trimesh", "scipy")

PROBE = r"""
import contextlib, io, json, sys
from pano3d.cli.main import main
results = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    results.append([code, err.getvalue(), [m for m in HEAVY if m in sys.modules]])
print(json.dumps(results))
""".replace("HEAVY", repr(HEAVY))


def test_argument_and_path_errors_do_not_import_torch(tmp_path: Path) -> None:
    missing = str(tmp_path / "missing")
    cases = {
        "predict without -o": ["predict", missing],
        "predict, wrong input path": ["predict", missing, "-o", str(tmp_path / "out")],
        "demo, too few frames": ["demo", "--frames", "1", "-o", str(tmp_path / "demo")],
        "demo, output is a file": ["demo", "-o", str(Path(__file__))],
        "eval, wrong --data": ["eval", "--data", missing, "--pred", missing],
        "eval, neither --pred nor --model": ["eval", "--data", missing],
        "query, wrong folder": ["query", missing, "a chair"],
        "train, wrong config": ["train", missing + ".yaml"],
        "convert, wrong checkpoint": ["convert", "pi3", missing, str(tmp_path / "m")],
        "unknown precision": ["predict", missing, "-o", str(tmp_path / "o"), "--precision", "fp16"],
        "synth, zero scenes": ["synth", str(tmp_path / "s"), "--scenes", "0"],
    }
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(list(cases.values()))],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    for name, (code, err, heavy) in zip(cases, json.loads(done.stdout)):
        lines = [line for line in err.splitlines() if line.strip()]
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, (name, code, err)
        assert heavy == [], f"{name}: imported {heavy} before the error ({lines[0]})"


def test_existing_names_what_is_missing(tmp_path: Path) -> None:
    assert existing(tmp_path, "folder") == tmp_path
    with pytest.raises(UserError, match=r"^input not found: .*nope \(no such file or folder\)$"):
        existing(tmp_path / "nope", "input")


def test_at_least_is_an_argparse_type() -> None:
    parse = at_least(2)
    assert parse("3") == 3
    for bad in ("1", "x", "2.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)
