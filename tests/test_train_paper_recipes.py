"""The two paper recipes run as shipped at toy scale (docs/training.md, "From official checkpoints to a
trained Pano3D model"): only paths, sizes, steps and frame counts are overridden; the backbones are the
tiny random-weight official-format fixtures converted with `pano3d convert`, the data `pano3d synth
--layout scannet | scannetpp`. The MUSt3R recipe also runs under `torchrun` with 2 processes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pano3d.convert.must3r import convert_must3r
from pano3d.convert.pi3 import convert_pi3
from pano3d.data.synth.writer import generate_dataset
from pano3d.train.logging import read_log
from support.train_support import REPO, subprocess_env

FIXTURES = REPO / "tests" / "fixtures"
RECIPES = {  # recipe -> (layout, fixture converter, transform size: multiples of the patch)
    "paper_must3r_scannet": ("scannet", "must3r", [64, 48]),
    "paper_pi3_scannetpp": ("scannetpp", "pi3", [70, 56]),
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("recipes")
    convert_must3r(FIXTURES / "must3r" / "checkpoint.pth", root / "must3r")
    convert_pi3(FIXTURES / "pi3" / "model.safetensors", root / "pi3")
    for layout in ("scannet", "scannetpp"):  # 2 train + 1 val scenes of 80 frames (4 at frame_step 20)
        generate_dataset(root / layout, scenes=3, frames=80, size=(64, 48), layout=layout, progress=False)
    return root


def toy_overrides(recipe: str, inputs, run_dir) -> list[str]:
    """The documented toy-scale overrides: paths, sizes, steps and frame counts only."""
    layout, weights, size = RECIPES[recipe]
    data = inputs / layout
    return [
        "steps=4", "eval_every=2", f"run_dir={run_dir}", f"task.options.init_from={inputs / weights}",
        f"task.options.real_data.root={data}", f"task.options.real_val_data.root={data}",
        f"task.options.transform.size=[{size[0]},{size[1]}]",
        "task.options.real_data.num_frames=4", "task.options.real_val_data.num_frames=4",
    ]  # fmt: skip


def _train(recipe: str, overrides: list[str], processes: int = 1) -> subprocess.CompletedProcess:
    launcher = [sys.executable, "-m", "pano3d"]
    if processes > 1:
        launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
                    str(processes), "-m", "pano3d"]  # fmt: skip
    command = [*launcher, "train", f"configs/{recipe}.yaml", *overrides]
    env = subprocess_env()
    return subprocess.run(command, env=env, cwd=REPO, capture_output=True, text=True, timeout=400)


def _check_run(run_dir, recipe: str, result: subprocess.CompletedProcess) -> None:
    assert result.returncode == 0, result.stderr[-3000:]
    assert "init_from" in result.stderr and "with the folder's sizes" in result.stderr
    evals = [r for r in read_log(run_dir / "log.jsonl") if r["kind"] == "eval"]
    assert [r["step"] for r in evals] == [2, 4]
    assert all("val_loss_geometry" in r and "val_loss_semantic" in r for r in evals)
    config = json.loads((run_dir / "model" / "config.json").read_text())
    size = RECIPES[recipe][2]
    if recipe == "paper_must3r_scannet":  # trained at 64x48, so that is the size predict uses
        assert config["config"]["backbone_config"]["img_size"] == max(size)
    assert len(config["config"]["head"]["class_names"]) == (20 if RECIPES[recipe][0] == "scannet" else 100)


@pytest.mark.slow
@pytest.mark.parametrize("recipe", sorted(RECIPES))
def test_paper_recipe_runs_at_toy_scale(inputs, tmp_path, recipe):
    run_dir = tmp_path / "run"
    result = _train(recipe, toy_overrides(recipe, inputs, run_dir))
    _check_run(run_dir, recipe, result)


@pytest.mark.slow
def test_must3r_recipe_under_torchrun_with_two_processes(inputs, tmp_path):
    run_dir = tmp_path / "run"
    overrides = toy_overrides("paper_must3r_scannet", inputs, run_dir)
    result = _train("paper_must3r_scannet", overrides, processes=2)
    _check_run(run_dir, "paper_must3r_scannet", result)
    assert [r["world_size"] for r in read_log(run_dir / "log.jsonl") if r["kind"] == "info"] == [2]
