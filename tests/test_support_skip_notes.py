"""The README's test command says when (and why) the viewer's browser tests did not run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from support.skip_notes import BROWSER_SETUP, browser_skip_note


class _Report:
    def __init__(self, nodeid: str, marks: tuple[str, ...], reason: str) -> None:
        self.nodeid, self.keywords = nodeid, {m: 1 for m in marks}
        self.longrepr = ("tests/test_viewer.py", 51, f"Skipped: {reason}")


def test_note_names_the_skipped_browser_tests_and_what_to_install():
    reason = "/usr/bin/chromium not installed (apt-get install chromium)"
    reports = [
        _Report("tests/test_viewer.py::test_a", ("chromium",), reason),
        _Report("tests/test_viewer.py::test_b", ("chromium",), reason),
        _Report("tests/test_x.py::test_c", (), "no AVX-512"),
    ]
    lines = browser_skip_note(reports)
    assert lines[0].startswith("2 viewer test(s)") and reason in lines[0] and "no AVX-512" not in lines[0]
    assert BROWSER_SETUP in lines[1] and "apt-get install chromium" in lines[1]
    assert lines[2:] == ["  skipped: tests/test_viewer.py::test_a", "  skipped: tests/test_viewer.py::test_b"]
    assert browser_skip_note(reports[2:]) == []


def test_the_summary_section_is_printed_by_a_real_run(tmp_path: Path):
    tests = Path(__file__).parent
    (tmp_path / "conftest.py").write_text(
        "import importlib.util, sys\n"
        f"sys.path.insert(0, {str(tests)!r})\n"
        f"spec = importlib.util.spec_from_file_location('suite_conftest', {str(tests / 'conftest.py')!r})\n"
        "suite = importlib.util.module_from_spec(spec)\nspec.loader.exec_module(suite)\n"
        "pytest_terminal_summary = suite.pytest_terminal_summary\n"
    )
    (tmp_path / "test_fake_viewer.py").write_text(
        "import pytest\n\n@pytest.mark.chromium\ndef test_in_browser():\n"
        "    pytest.skip('/usr/bin/chromium not installed (apt-get install chromium)')\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert "browser tests not run" in done.stdout and "apt-get install chromium" in done.stdout, done.stdout
