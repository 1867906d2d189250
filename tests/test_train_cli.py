from pathlib import Path

from pano3d.cli.main import main
from pano3d.train.checkpoint import latest_checkpoint
from support.train_support import toy_config, write_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_train_tiny_recipe_then_resume_with_flags_between_overrides(tmp_path, capsys):
    run_dir = tmp_path / "run"
    args = [str(CONFIGS / "tiny.yaml"), f"run_dir={run_dir}", "steps=12", "log.progress=false"]
    assert main(["train", *args]) == 0
    assert "trained 12 steps" in capsys.readouterr().out
    assert latest_checkpoint(run_dir).name == "step-00000012"
    # flags may sit between the config file and the overrides
    assert main(["train", str(CONFIGS / "tiny.yaml"), "--resume", "--device", "cpu", f"run_dir={run_dir}",
                 "steps=20", "log.progress=false"]) == 0
    assert latest_checkpoint(run_dir).name == "step-00000020"


def test_unknown_override_is_one_line_exit_2(tmp_path, capsys):
    config = write_config(toy_config(tmp_path / "run"), tmp_path / "c.yaml")
    assert main(["train", str(config), "schedule.warmup=3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    allowed = "allowed keys: decay_at, decay_factor, kind, min_factor, warmup_steps"
    assert f"unknown config key 'schedule.warmup'; {allowed}" in err


def test_unknown_key_in_file_and_missing_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: 3\noptim: {lr: 1e-3, wd: 0.1}\n")
    assert main(["train", str(bad)]) == 2
    assert "unknown config key 'wd' in 'optim'; allowed keys:" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "missing.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err


def test_resume_without_checkpoint_and_fresh_run_over_checkpoints(tmp_path, capsys):
    config = write_config(toy_config(tmp_path / "run", steps=10), tmp_path / "c.yaml")
    assert main(["train", str(config), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["train", str(config)]) == 0
    assert main(["train", str(config)]) == 2
    assert "pass --resume" in capsys.readouterr().err


def test_cuda_requested_without_cuda(tmp_path, capsys, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    config = write_config(toy_config(tmp_path / "run"), tmp_path / "c.yaml")
    assert main(["train", str(config), "--device", "cuda"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
