"""Bad-input corpus of `pano3d eval`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- eval


@case("eval-no-arguments")
def _(tmp, env):
    return ["eval", "-o", tmp / "r.json"], tmp / "r.json", ("--data",)


@case("eval-missing-data-folder")
def _(tmp, env):
    (tmp / "pred").mkdir()
    return (
        ["eval", "--data", tmp / "nope", "--pred", tmp / "pred", "-o", tmp / "r.json"],
        tmp / "r.json",
        ("nope",),
    )


@case("eval-empty-data-folder")
def _(tmp, env):
    (tmp / "data").mkdir()
    (tmp / "pred").mkdir()
    argv = ["eval", "--data", tmp / "data", "--pred", tmp / "pred", "-o", tmp / "r.json", "--quiet"]
    return argv, tmp / "r.json", ("data",)


@case("eval-bad-shard")
def _(tmp, env):
    (tmp / "data").mkdir()
    argv = ["eval", "--data", tmp / "data", "--pred", tmp / "data", "--shard", "4/2"]
    return argv, tmp / "data", ("--shard",)


@case("eval-merge-garbage-json")
def _(tmp, env):
    (tmp / "a.json").write_text("{oops")
    return ["eval", "--merge", tmp / "a.json", "-o", tmp / "r.json"], tmp / "r.json", ("a.json",)


@case("eval-merge-not-a-report")
def _(tmp, env):
    (tmp / "a.json").write_text('{"format": "something-else"}')
    return ["eval", "--merge", tmp / "a.json", "-o", tmp / "r.json"], tmp / "r.json", ("a.json", "report")


@case("eval-merge-without-output")
def _(tmp, env):
    (tmp / "a.json").write_text("{}")
    return ["eval", "--merge", tmp / "a.json"], tmp / "a.json", ("-o",)


@case("eval-drop-in-without-gt")
def _(tmp, env):
    return ["eval", "scannet-instance", "--pred", tmp], tmp / "r.json", ("--gt",)


@case("eval-drop-in-missing-folders")
def _(tmp, env):
    argv = ["eval", "scannet-semantic", "--gt", tmp / "gt", "--pred", tmp / "pred", "-o", tmp / "r.json"]
    return argv, tmp / "r.json", ("does not exist",)


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 9
