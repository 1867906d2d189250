"""Every option of every verb says what it does, and the precision option is named as the README names it."""

from __future__ import annotations

import argparse

from pano3d.cli.main import build_parser


def _verbs() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_option_has_help_text():
    missing = [
        f"pano3d {verb} {'/'.join(action.option_strings) or action.dest}"
        for verb, parser in _verbs().items()
        for action in parser._actions
        if not isinstance(action, argparse._HelpAction) and not (action.help or "").strip()
    ]
    assert not missing, f"options without help: {missing}"


def test_precision_is_the_main_name_and_dtype_an_alias():
    for verb in ("predict", "demo"):
        action = next(a for a in _verbs()[verb]._actions if "--precision" in a.option_strings)
        assert action.option_strings == ["--precision", "--dtype"] and action.dest == "precision"
        assert "auto" in action.help and "fp32" in action.help and "opt-in" in action.help
        argv = ["photos", "-o", "out"] if verb == "predict" else []
        assert _verbs()[verb].parse_args([*argv, "--dtype", "int8"]).precision == "int8"
