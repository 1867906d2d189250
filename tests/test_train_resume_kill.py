"""Kill a `pano3d train` process with SIGKILL mid-run, resume it, compare with an unbroken run."""

import os
import random
import signal
import subprocess
import sys
import time

import pytest
import torch

from pano3d.train.checkpoint import checkpoint_dirs
from pano3d.train.trainer import Trainer
from train_support import REPO, load_weights, run_cli, subprocess_env, toy_config, write_config

pytestmark = pytest.mark.slow


def wait_for_checkpoint(run_dir, process, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not checkpoint_dirs(run_dir):
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_then_resume_equals_uninterrupted_run_bit_for_bit(tmp_path):
    overrides = {"steps": 120, "checkpoint": {"every": 15, "keep_last": 2}, "eval_every": 25}
    cfg = toy_config(tmp_path / "killed", **overrides)
    slow_options = {**cfg.task.options, "step_sleep_s": 0.01}  # ~1.5 s of training to kill into
    config_path = write_config(cfg, tmp_path / "killed.yaml")
    process = subprocess.Popen(
        [sys.executable, "-m", "pano3d", "train", str(config_path), f"task.options={slow_options}"],
        env=subprocess_env(), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        wait_for_checkpoint(tmp_path / "killed", process)
        time.sleep(random.Random(7).uniform(0.0, 0.3))
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed" / "model.safetensors").exists(), "run finished before the kill"
    killed_at = checkpoint_dirs(tmp_path / "killed")[-1].name
    assert killed_at != "step-00000120"

    resumed = run_cli("train", str(config_path), "--resume")
    assert resumed.returncode == 0, resumed.stderr

    Trainer(toy_config(tmp_path / "unbroken", **overrides)).fit()
    expected = load_weights(tmp_path / "unbroken" / "model.safetensors")
    got = load_weights(tmp_path / "killed" / "model.safetensors")
    assert expected.keys() == got.keys()
    for name in expected:
        assert torch.equal(expected[name], got[name]), f"{name} differs after resuming from {killed_at}"
