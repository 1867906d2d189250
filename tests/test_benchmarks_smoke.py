"""Smoke tests: the benchmark scripts run end to end on tiny configs (no timing assertions)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from support.cpu_capability import needs_bf16_autocast

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, timeout: float = 300) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_matmul_peak(tmp_path):
    _run("matmul_peak.py", "--size", "64", "--repeats", "1", "-o", str(tmp_path / "m.json"))
    record = json.loads((tmp_path / "m.json").read_text())
    assert set(record["gflops"]) == {"fp32", "bf16", "bf16_autocast"} and "load_average_before" in record


@needs_bf16_autocast
def test_bf16_leaves_the_demo_segmentation_unchanged(tmp_path):
    """The shipped model on the demo scene, fp32 vs bf16 autocast. Measured with the v2 model on the
    AVX2 EPYC: 98.75 % of the pixels keep their class and 99.29 % their instance, 2D mIoU 37.44 % vs
    37.48 % (benchmarks/results/bf16_segmentation_avx2_v2_model.json; v1, whose output was mostly
    walls and floors, kept 99.90 %; docs/performance.md §9c)."""
    out = tmp_path / "s.json"
    # the network's own cameras: the precision's effect on its outputs. With the shipped folder's
    # cameras from matches the points differ more (p99 0.12 of the scene radius, measured in
    # session 13): the RANSAC camera solver's own uncertainty, larger than bf16's (docs/performance.md §9c)
    _run("bf16_segmentation.py", "--scenes", "1", "--cameras", "pointmaps", "-o", str(out))
    (row,) = json.loads(out.read_text())["rows"]
    assert row["semantic_agreement"] >= 0.98 and row["instance_agreement"] >= 0.985
    assert abs(row["miou2d"]["fp32"] - row["miou2d"]["bf16"]) <= 0.005
    assert row["points_rel_err_p99"] <= 1e-2


def test_prepack_speed_tiny(tmp_path):
    out = tmp_path / "p.json"
    args = ["--preset", "tiny", "--frames", "3", "--size", "32", "--repeats", "1", "-o", str(out)]
    _run("prepack_speed.py", *args)
    seconds = json.loads(out.read_text())["seconds"]
    assert set(seconds) == {"fp32 dense", "fp32 prepacked", "bf16 dense", "bf16 prepacked"}


def test_backbone_speed_tiny(tmp_path):
    out = tmp_path / "b.json"
    _run(
        "backbone_speed.py", "--backbones", "online", "all_to_all", "--presets", "tiny", "--frames", "2",
        "--size", "64", "--dtypes", "fp32", "-o", str(out),
    )  # fmt: skip
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 2 and all("load_average" in r and r["cpu_s"] >= 0 for r in rows)


def test_postprocess_speed_tiny(tmp_path):
    out = tmp_path / "p.json"
    _run(
        "postprocess_speed.py",
        "--frames",
        "1",
        "--size",
        "32",
        "--queries",
        "4",
        "--classes",
        "3",
        "-o",
        str(out),
    )
    assert json.loads(out.read_text())["rows"][0]["points"] == 32 * 32


def test_streaming_memory_tiny(tmp_path):
    out = tmp_path / "s.json"
    _run(
        "streaming_memory.py", "--preset", "tiny", "--frames", "12", "--size", "64", "--keyframes", "3",
        "--chunk", "4", "-o", str(out), "--plot", str(tmp_path / "s.png"),
    )  # fmt: skip
    record = json.loads(out.read_text())
    assert record["frames"] == 12 and len(record["trace"]) == 3 and (tmp_path / "s.png").is_file()


def test_gpu_timing_cpu_smoke(tmp_path):
    out = tmp_path / "g.json"
    _run(
        "gpu_timing.py", "--device", "cpu", "--presets", "tiny", "tiny", "--frames", "2", "--size", "64",
        "--repeats", "1", "--warmup", "0", "--dtype", "fp32", "-o", str(out),
    )  # fmt: skip
    assert [r["model"] for r in json.loads(out.read_text())["rows"]] == ["online", "all_to_all"]


@pytest.mark.parametrize("compare", [False, True])
def test_roofline_counts_flops_on_meta(tmp_path, compare):
    out = tmp_path / "r.json"
    args = ["-o", str(out)]
    if compare:
        peak = tmp_path / "peak.json"
        peak.write_text(json.dumps({"gflops": {"fp32": 100.0, "bf16": 200.0, "bf16_autocast": 200.0}}))
        cmp = tmp_path / "cmp.json"
        side = {"min_wall_s": 10.0, "min_cpu_s": 20.0}
        cmp.write_text(
            json.dumps({"threads": 2, "results": [{"model": "pi3", "sides": {"ours_bf16": side}}]})
        )
        args += ["--compare", str(cmp), "--peak", str(peak)]
    else:
        args += ["--compare", str(tmp_path / "none.json")]
    _run("roofline.py", *args)
    record = json.loads(out.read_text())
    assert record["flops"]["must3r"]["total"] > 1e12 and record["flops"]["pi3"]["total"] > 1e12
    assert len(record["rows"]) == (1 if compare else 0)


def test_official_compare_needs_the_official_code(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "official_compare.py"), "--official-root", str(tmp_path),
         "--models", "pi3", "-o", str(tmp_path / "c.json")],
        capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode != 0 and "pi3" in proc.stderr


def test_block_profile_tiny():
    out = _run("block_profile.py", "--frames", "1", "--dim", "64", "--heads", "2", "--calls", "1")
    assert "mkl linears" in out and "onednn linears" in out and "load" in out


def test_block_compile_tiny_without_the_official_code(tmp_path):
    out = _run(
        "block_compile.py", "--official-root", str(tmp_path), "--frames", "1", "--dim", "64", "--heads", "2",
        "--rounds", "1", "--sides", "mkl", "onednn", "-o", str(tmp_path / "b.json"),
    )  # fmt: skip
    record = json.loads((tmp_path / "b.json").read_text())
    assert set(record["times_s"]) == {"mkl", "onednn"} and "load after" in out
    assert record["rel_err"]["onednn"] < 1e-5


def test_panst3r_official_compare_needs_the_official_code(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "panst3r_official_compare.py"), "--panst3r-root",
         str(tmp_path), "-o", str(tmp_path / "c.json")],
        capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 2 and "naver/panst3r" in proc.stderr
    assert not (tmp_path / "c.json").exists()
