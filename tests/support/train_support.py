"""Helpers shared by the trainer tests: a small toy config, weight comparison, training scripts."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import safetensors.torch

from pano3d.config import from_dict, save_config
from pano3d.train.config import TrainConfig

REPO = Path(__file__).resolve().parents[2]  # tests/support/ -> the repository root


def toy_config(run_dir: Path, **overrides) -> TrainConfig:
    """A deterministic fp32 CPU toy recipe; `overrides` replace top-level / nested dict entries."""
    data = {
        "run_dir": str(run_dir),
        "steps": 30,
        "seed": 3,
        "device": "cpu",
        "precision": "fp32",
        "deterministic": True,
        "threads": 1,
        "task": {"name": "toy", "options": {"num_samples": 40, "hidden": 16, "dropout": 0.2}},
        "optim": {"lr": 5e-3, "groups": {"segmentation": {"lr": 5e-3, "weight_decay": 0.05}}},
        "schedule": {"warmup_steps": 4, "decay_at": [0.5, 0.8], "decay_factor": 0.5},
        "data": {"batch_size": 8},
        "checkpoint": {"every": 10, "keep_last": 2},
        "log": {"every": 5, "progress": False},
    }
    for key, value in overrides.items():
        if isinstance(value, dict):
            data[key] = {**data.get(key, {}), **value}
        else:
            data[key] = value
    return from_dict(TrainConfig, data)


def write_config(cfg: TrainConfig, path: Path) -> Path:
    save_config(cfg, path)
    return path


def load_weights(path: Path) -> dict:
    return safetensors.torch.load_file(str(path))


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    env.pop("RANK", None)
    env.pop("WORLD_SIZE", None)
    return env


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pano3d", *args],
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )


def load_training_script(name: str):
    """`training/<name>.py` imported as a module (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "training" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
