"""Bad-input corpus of `pano3d query`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import pytest

from support.reliability_cases import Cases

CASES = Cases()
case = CASES.case

# ----- query


@case("query-missing-output-folder")
def _(tmp, env):
    return ["query", tmp / "nope", "chair"], tmp / "nope", ("nope", "not found")


@case("query-corrupt-predictions")
def _(tmp, env):
    (tmp / "out").mkdir()
    (tmp / "out" / "predictions.npz").write_bytes(b"PK\x03\x04 not really a zip")
    return ["query", tmp / "out", "chair"], tmp / "out", ("predictions.npz",)


@case("query-empty-text")
def _(tmp, env):
    (tmp / "out").mkdir()
    return ["query", tmp / "out", "  "], tmp / "out", ("empty",)


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 3
