"""Bad-input corpus of `pano3d synth`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- synth


@case("synth-size-not-wxh")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "64", "--quiet"], tmp / "out", ("--size", "WIDTHxHEIGHT")


@case("synth-size-zero")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "0x0", "--quiet"], tmp / "out", ("--size",)


@case("synth-size-enormous")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "100000x100000", "--quiet"], tmp / "out", ("--size", "4096")


@case("synth-scenes-zero")
def _(tmp, env):
    return ["synth", tmp / "out", "--scenes", "0", "--quiet"], tmp / "out", ("--scenes",)


@case("synth-frames-negative")
def _(tmp, env):
    return ["synth", tmp / "out", "--frames", "-3", "--quiet"], tmp / "out", ("--frames",)


@case("synth-scenes-not-a-number")
def _(tmp, env):
    return ["synth", tmp / "out", "--scenes", "many"], tmp / "out", ("--scenes",)


@case("synth-output-is-a-file")
def _(tmp, env):
    (tmp / "out").write_text("keep me")
    return ["synth", tmp / "out", "--size", "16x16", "--frames", "1", "--quiet"], tmp / "out", ("file",)


@case("synth-output-under-a-file")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["synth", tmp / "afile" / "out", "--size", "16x16", "--frames", "1", "--quiet"]
    return argv, tmp / "afile", ("afile",)


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 8
