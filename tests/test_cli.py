import subprocess
import sys

from pano3d.cli.main import VERBS, main


def test_every_verb_has_help(capsys):
    for verb in VERBS:
        try:
            main([verb, "--help"])
        except SystemExit as exc:
            assert exc.code == 0
    out = capsys.readouterr().out
    assert "usage" in out


def test_unknown_verb_exit_2_one_line():
    proc = subprocess.run([sys.executable, "-m", "pano3d", "frobnicate"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
