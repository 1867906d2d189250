"""Stop a `pano3d train` process mid-run (SIGKILL: no warning; SIGTERM: graceful stop with a
checkpoint), resume it, compare with an unbroken run."""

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
from support.train_support import REPO, load_weights, run_cli, subprocess_env, toy_config, write_config

pytestmark = pytest.mark.slow


def wait_for_checkpoint(run_dir, process, timeout=300.0):  # generous: a loaded machine starts slowly
    deadline = time.monotonic() + timeout
    while not checkpoint_dirs(run_dir):
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
@pytest.mark.parametrize("signal_name, workers", [("SIGKILL", 0), ("SIGTERM", 1)])
def test_stop_then_resume_equals_uninterrupted_run_bit_for_bit(tmp_path, signal_name, workers):
    stop_signal = getattr(signal, signal_name)
    overrides = {"steps": 120, "checkpoint": {"every": 15, "keep_last": 2}, "eval_every": 25,
                 "data": {"batch_size": 8, "num_workers": workers}}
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
        os.kill(process.pid, stop_signal)
        process.wait(timeout=180)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert not (tmp_path / "killed" / "model.safetensors").exists(), "run finished before the signal"
    killed_at = checkpoint_dirs(tmp_path / "killed")[-1].name
    assert killed_at != "step-00000120"
    if signal_name == "SIGKILL":
        assert process.returncode == -signal.SIGKILL
    else:  # finished its step, wrote a checkpoint there, exited 128 + 15
        assert process.returncode == 143, process.stderr.read()
        stopped_at = int(killed_at.split("-")[1])
        assert f"stopped by SIGTERM at step {stopped_at}" in process.stderr.read()

    resumed = run_cli("train", str(config_path), "--resume", timeout=900)
    assert resumed.returncode == 0, resumed.stderr

    Trainer(toy_config(tmp_path / "unbroken", **overrides)).fit()
    expected = load_weights(tmp_path / "unbroken" / "model.safetensors")
    got = load_weights(tmp_path / "killed" / "model.safetensors")
    assert expected.keys() == got.keys()
    for name in expected:
        assert torch.equal(expected[name], got[name]), f"{name} differs after resuming from {killed_at}"
