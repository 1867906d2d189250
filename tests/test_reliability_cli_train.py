"""Bad-input corpus of `pano3d train`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

from pathlib import Path

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- train


def _toy_config(tmp: Path, text: str | None = None) -> Path:
    path = tmp / "toy.yaml"
    path.write_text(text if text is not None else f"run_dir: {tmp / 'run'}\nsteps: 2\ntask:\n  name: toy\n")
    return path


@case("train-missing-config")
def _(tmp, env):
    return ["train", tmp / "nope.yaml"], tmp / "run", ("nope.yaml", "not found")


@case("train-config-invalid-yaml")
def _(tmp, env):
    return ["train", _toy_config(tmp, "steps: [1, 2\n")], tmp / "run", ("toy.yaml", "not valid")


@case("train-config-not-a-mapping")
def _(tmp, env):
    return ["train", _toy_config(tmp, "- 1\n- 2\n")], tmp / "run", ("mapping",)


@case("train-unknown-key")
def _(tmp, env):
    return ["train", _toy_config(tmp, "stepz: 3\n")], tmp / "run", ("stepz", "steps")


@case("train-bad-literal-value")
def _(tmp, env):
    argv = ["train", _toy_config(tmp), "precision=fp16"]
    return argv, tmp / "run", ("precision", "fp16", "allowed", "bf16")


@case("train-bad-nonfinite-policy")
def _(tmp, env):
    argv = ["train", _toy_config(tmp), "nonfinite=ignore"]
    return argv, tmp / "run", ("nonfinite", "allowed", "stop", "skip")


@case("train-bad-type")
def _(tmp, env):
    return ["train", _toy_config(tmp), "steps=lots"], tmp / "run", ("steps", "integer")


@case("train-bad-range")
def _(tmp, env):
    return ["train", _toy_config(tmp), "optim.lr=-1"], tmp / "run", ("optim.lr",)


@case("train-malformed-override")
def _(tmp, env):
    return ["train", _toy_config(tmp), "steps"], tmp / "run", ("key=value",)


@case("train-unknown-task")
def _(tmp, env):
    return ["train", _toy_config(tmp), "task.name=chess"], tmp / "run", ("task.name", "toy")


@case("train-resume-without-checkpoint")
def _(tmp, env):
    return ["train", _toy_config(tmp), "--resume"], tmp / "run", ("--resume", "no checkpoint")


@case("train-run-dir-under-a-file")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["train", _toy_config(tmp), f"run_dir={tmp / 'afile' / 'run'}"]
    return argv, tmp / "afile", ("run_dir", "afile")


@case("train-export-path-under-a-file-fails-before-training")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["train", _toy_config(tmp), f"export_path={tmp / 'afile' / 'm.safetensors'}"]
    return argv, tmp / "afile", ("export_path", "afile")  # and no run folder: nothing was trained


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 13
