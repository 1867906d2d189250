"""benchmarks/gpu_check.py: every stage's CPU dry run (`--device cpu --quick`), and the runner's
robustness (a failing or overrunning stage reports and the others still run)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu_check.py"
STAGES = ["env", "cuda", "train", "timing", "throughput", "recipe"]


def _module(name: str):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout, env=env,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    """All six stages on CPU at tiny sizes, the recipe from the throughput stage of the same call."""
    out = tmp_path_factory.mktemp("gpu_check")
    proc = _run("--device", "cpu", "--quick", "--out", str(out), "--stages", *STAGES,
                "--budget-s", "900", "--recipe-s", "120")  # fmt: skip
    return out, proc, json.loads((out / "gpu_check.json").read_text())


@pytest.mark.slow
def test_every_stage_runs_on_cpu_and_reports(dry_run):
    out, proc, report = dry_run
    stages = report["stages"]
    assert list(stages) == STAGES
    failed = {k: (s["status"], s["error"]) for k, s in stages.items() if s["status"] != "ok"}
    assert not failed and proc.returncode == 0, (failed, proc.stdout[-2000:])
    for stage in stages.values():
        assert stage["result"]["checks"] and all(stage["result"]["checks"].values())
        assert stage["seconds"] <= stage["budget_s"] + 15
    log = (out / "gpu_check.log").read_text()
    assert all(f"===== stage {name}" in log for name in STAGES)
    # outputs of the device tool come back from at most 8 files, two folders down
    files = [p for p in out.rglob("*") if p.is_file()]
    assert all(len(p.relative_to(out).parts) <= 3 for p in files)


def test_cuda_stage_compares_every_fixture_and_the_cli(dry_run):
    result = dry_run[2]["stages"]["cuda"]["result"]
    assert set(result["fixtures"]) == {"must3r", "pi3", "panst3r"}
    for row in result["fixtures"].values():
        assert max(row["cpu_vs_official"].values()) <= 1e-4 and max(row["vs_cpu"].values()) == 0.0
    assert set(result["predictions"]) == {"must3r", "pi3", "panst3r", "shipped"}
    assert result["cli"]["missing"] == [] and set(result["cli"]["per_frame_files"]) == {
        "semantic", "instance", "panoptic", "overlay"
    }  # fmt: skip


def test_train_stage_resumes_exactly_under_torchrun(dry_run):
    result = dry_run[2]["stages"]["train"]["result"]
    assert result["unbroken"]["start_record"][0]["ddp"] is True
    assert 0 < result["stopped"]["checkpoint_step"] < 50 and result["resumed_differs_in"] == []


def test_throughput_recipe_and_its_weights(dry_run, tmp_path):
    out, _, report = dry_run
    recipe = report["stages"]["throughput"]["result"]["recipe"]
    assert recipe["batch_size"] == 2 and recipe["steps"] == 6 and 0 < recipe["scenes_per_item"] <= 0.25
    assert f"data.batch_size={recipe['batch_size']}" in recipe["overrides"]
    trained = report["stages"]["recipe"]["result"]
    assert trained["overrides"] == recipe["overrides"] and trained["steps_done"] >= 1
    manifest = json.loads((out / "recipe" / "manifest.json").read_text())
    assert len(manifest["parts"]) >= 2  # the dry run splits at 256 KiB to exercise the joining
    proc = _run("--join", str(out / "recipe"), str(tmp_path / "model"))
    assert proc.returncode == 0, proc.stderr
    from pano3d.model import Pano3D

    model = Pano3D.from_pretrained(tmp_path / "model")
    from safetensors.torch import load_file

    state = load_file(str(tmp_path / "model" / "model.safetensors"))
    assert all(v.dtype == torch.bfloat16 for v in state.values() if v.is_floating_point())
    assert sum(p.numel() for p in model.parameters()) > 0


def test_a_failing_stage_reports_and_the_next_still_runs(tmp_path):
    """`--device cuda` on a machine without CUDA: env's check fails, the cuda stage still runs and
    reports its error; the JSON is complete and the exit code 1."""
    if torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA")
    proc = _run("--device", "cuda", "--quick", "--out", str(tmp_path), "--stages", "env", "cuda",
                "--budget-s", "120")  # fmt: skip
    stages = json.loads((tmp_path / "gpu_check.json").read_text())["stages"]
    assert proc.returncode == 1
    assert stages["env"]["status"] == "failed" and "device usable" in stages["env"]["error"]
    assert stages["cuda"]["status"] == "error" and "CUDA is not available" in stages["cuda"]["error"]
    assert "finished" in json.loads((tmp_path / "gpu_check.json").read_text())


def test_a_stage_past_its_budget_is_stopped_with_its_partial_result(tmp_path):
    proc = _run("--device", "cpu", "--quick", "--out", str(tmp_path), "--stages", "cuda", "--budget-s", "0.5",
                "--grace-s", "1")  # fmt: skip
    stage = json.loads((tmp_path / "gpu_check.json").read_text())["stages"]["cuda"]
    assert proc.returncode == 1 and stage["status"] == "timeout" and stage["seconds"] < 30


def test_recipe_derivation_and_part_splitting(tmp_path):
    train = _module("gpu_check_train")
    rates = [
        {"batch": 2, "steps_per_s": 4.0, "samples_per_s": 8.0},
        {"batch": 4, "steps_per_s": 3.0, "samples_per_s": 12.0},
        {"batch": 8, "steps_per_s": 1.4, "samples_per_s": 11.2},
    ]
    scenes = {"scenes_per_s": 8.0, "workers": 16}
    recipe = train.derive_recipe(rates, None, scenes, cpus=16, budget_s=400, setup_s=100)
    assert recipe["batch_size"] == 4 and recipe["steps"] == int(3.0 * 300 * 0.9)
    assert recipe["lr_scale"] == pytest.approx(2**0.5) and recipe["num_workers"] == 15
    # 12 samples/s need 3 scenes/s at 0.25 per item; 15 workers render 7.5/s: 0.25 holds
    assert recipe["scenes_per_item"] == 0.25
    slow = train.derive_recipe(rates, None, {"scenes_per_s": 1.0, "workers": 16}, 16, 400, 100)
    assert slow["scenes_per_item"] == pytest.approx(0.8 * 1.0 * 15 / 16 / 12.0)
    data = {"optim": {"lr": 1e-3, "groups": {"encoder": {"lr": 5e-5}}}}
    overrides = train.recipe_overrides(recipe, data)
    assert "optim.groups.encoder.lr=7.0711e-05" in overrides  # a float YAML reads back as a float

    blob = tmp_path / "model.safetensors"
    blob.write_bytes(os.urandom(2500))
    parts = tmp_path / "parts"
    manifest = train.split_parts(blob, parts, part_bytes=1000)
    assert [p["bytes"] for p in manifest["parts"]] == [1000, 1000, 500]
    (parts / "config.json").write_text("{}")
    joined = train.join_parts(parts, tmp_path / "joined")
    assert (joined / "model.safetensors").read_bytes() == blob.read_bytes()
    (parts / "model.safetensors.part-01").write_bytes(b"x" * 1000)
    with pytest.raises(SystemExit, match="sha256"):
        train.join_parts(parts, tmp_path / "joined_again")


def test_packages_listing_names_what_is_missing():
    proc = _run("--packages")
    assert proc.returncode == 0 and "torch" in proc.stdout and "embreex" in proc.stdout


def test_shell_wrapper_lists_packages_and_runs_the_check(tmp_path):
    """What the device machine runs: `bash benchmarks/gpu_check.sh ...` (the env stage alone here)."""
    if list((ROOT / ".whl").glob("*.whl")):
        pytest.skip("prepared wheels in .whl/ are for the GPU machine's Python 3.12")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PY": sys.executable}
    proc = subprocess.run(
        ["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--device", "cpu", "--quick", "--stages", "env",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, env=env, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "threadpoolctl" in proc.stderr and "stage env        ok" in proc.stdout
    assert json.loads((tmp_path / "gpu_check.json").read_text())["stages"]["env"]["status"] == "ok"
