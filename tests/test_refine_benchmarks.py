"""Smoke tests: benchmarks/refine_synth.py on a tiny perturbed-camera config, and
benchmarks/refine_time.py on a tiny random-weight model's frames."""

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


def test_refine_time_benchmark_times_each_length_and_its_stages(tmp_path):
    from support.eval_support import tiny_model_and_scene

    model, data = tiny_model_and_scene(tmp_path, frames=6, size="96x72")
    out = tmp_path / "t.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "refine_time.py"), str(data / "scene_0000" / "color"),
         "--model", str(model), "--frames", "4", "6", "-o", str(out)],
        capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert [row["frames"] for row in result["rows"]] == [4, 6] and result["cpu_flags"] is not None
    for row in result["rows"]:
        assert row["report"]["frames"] == row["frames"] and row["predict_cpu"] > 0 and row["refine_wall"] > 0
        assert set(row["stages_wall"]) >= {"features + matching + verification", "tracks"}
        assert row["stages_wall"]["features + matching + verification"] > 0  # the profile sees the steps
