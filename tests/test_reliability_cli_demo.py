"""Bad-input corpus of `pano3d demo`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- demo


@case("demo-too-few-frames")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--frames", "1", "--quiet"], tmp / "out", ("--frames",)


@case("demo-negative-scene")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--scene", "-1", "--quiet"], tmp / "out", ("--scene",)


@case("demo-unknown-model")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--model", "nope-model", "--quiet"], tmp / "out", ("nope-model",)


@case("demo-bad-size")
def _(tmp, env):
    argv = ["demo", "-o", tmp / "out", "--model", env.model, "--size", "big", "--quiet"]
    return argv, tmp / "out", ("--size",)


@case("demo-output-is-a-file")
def _(tmp, env):
    (tmp / "out").write_text("keep me")
    argv = ["demo", "-o", tmp / "out", "--model", env.model, "--frames", "2", "--size", "32x32", "--quiet"]
    return argv, tmp / "out", ("not a folder",)


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 5
