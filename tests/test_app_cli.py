"""`pano3d app` on the command line: help, bad arguments (exit 2, one line), no gradio import."""

import sys

from pano3d.cli.main import main


def _error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_help_lists_the_app_and_its_options(capsys):
    assert main(["app", "--help"]) == 0
    out = capsys.readouterr().out
    for option in ("--model", "--host", "--port", "--models-dir", "--max-files"):
        assert option in out
    assert main(["--help"]) == 0
    assert "app" in capsys.readouterr().out


def test_bad_arguments_are_one_line_errors_before_gradio_loads(capsys, tmp_path, monkeypatch):
    for name in (
        "GRADIO_ANALYTICS_ENABLED",
        "HF_HUB_OFFLINE",
        "TRANSFORMERS_OFFLINE",
        "HF_HUB_DISABLE_TELEMETRY",
    ):
        monkeypatch.setenv(name, "1")  # restored after the test
    had_gradio = "gradio" in sys.modules
    assert "70000" in _error(capsys, ["app", "--port", "70000"])
    assert "missing" in _error(capsys, ["app", "--model", str(tmp_path / "missing")])
    assert "not_here" in _error(capsys, ["app", "--models-dir", str(tmp_path / "not_here")])
    assert "--max-files" in _error(capsys, ["app", "--max-files", "0"])
    assert "cuda" in _error(capsys, ["app", "--device", "cuda:7"])
    assert ("gradio" in sys.modules) == had_gradio


def test_without_gradio_the_app_says_which_extra_to_install(capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "gradio" else real(name, *a)
    )
    assert "pip install 'pano3d[app]'" in _error(capsys, ["app"])
