"""Bad-input corpus of `pano3d convert`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import random

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- convert


@case("convert-missing-source")
def _(tmp, env):
    return ["convert", "must3r", tmp / "nope.pth", tmp / "out"], tmp / "out", ("nope.pth",)


@case("convert-garbage-pth")
def _(tmp, env):
    (tmp / "x.pth").write_bytes(random.Random(2).randbytes(2048))  # made the unpickler raise IndexError
    return ["convert", "must3r", tmp / "x.pth", tmp / "out"], tmp / "out", ("x.pth",)


@case("convert-source-is-a-folder")
def _(tmp, env):
    (tmp / "ckpt").mkdir()
    return ["convert", "must3r", tmp / "ckpt", tmp / "out"], tmp / "out", ("ckpt",)


@case("convert-pi3-pickle-refused")
def _(tmp, env):
    (tmp / "pi3.pth").write_bytes(b"\x80\x04K\x01.")
    return ["convert", "pi3", tmp / "pi3.pth", tmp / "out"], tmp / "out", ("safetensors",)


@case("convert-pi3-truncated-safetensors")
def _(tmp, env):
    data = (env.model / "model.safetensors").read_bytes()
    (tmp / "pi3.safetensors").write_bytes(data[:100])
    return ["convert", "pi3", tmp / "pi3.safetensors", tmp / "out"], tmp / "out", ("pi3.safetensors",)


@case("convert-pi3-wrong-weights")
def _(tmp, env):
    (tmp / "pi3.safetensors").write_bytes((env.model / "model.safetensors").read_bytes())
    return ["convert", "pi3", tmp / "pi3.safetensors", tmp / "out"], tmp / "out", ("pi3.safetensors",)


@case("convert-memory-mode-with-pi3")
def _(tmp, env):
    argv = ["convert", "pi3", tmp / "a.safetensors", tmp / "out", "--memory-mode", "kv"]
    return argv, tmp / "out", ("--memory-mode",)


@case("convert-output-contains-the-source")
def _(tmp, env):
    from conftest import FIXTURES

    (tmp / "ckpt").mkdir()
    (tmp / "ckpt" / "must3r.pth").write_bytes((FIXTURES / "must3r" / "checkpoint.pth").read_bytes())
    return (
        ["convert", "must3r", tmp / "ckpt" / "must3r.pth", tmp / "ckpt"],
        tmp / "ckpt",
        ("contains the input",),
    )


@case("convert-output-is-a-non-empty-user-folder")
def _(tmp, env):
    from conftest import FIXTURES

    (tmp / "docs").mkdir()
    (tmp / "docs" / "a.txt").write_text("keep")
    argv = ["convert", "must3r", FIXTURES / "must3r" / "checkpoint.pth", tmp / "docs"]
    return argv, tmp / "docs", ("not a model folder",)


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 9
