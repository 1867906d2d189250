"""Smoke test: benchmarks/refine_synth.py runs end to end on a tiny perturbed-camera config."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pycolmap")

ROOT = Path(__file__).resolve().parents[1]


def test_refine_synth_benchmark_writes_its_report(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "refine_synth.py"), "--scenes", "1", "--frames", "4",
         "--size", "128x96", "--perturb", "2,4,1.05", "--matcher", "sift", "-o", str(out)],
        capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert len(report["rows"]) == 1 and report["rows"][0]["report"]["frames"] == 4
    assert set(report["summary"]["model"]) == set(report["summary"]["refined"])
