"""Shared test setup: deterministic, few threads, fixture paths."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
# precision probes of the test run go to a cache of its own, never the user's
_PROBE_CACHE = os.path.join(tempfile.mkdtemp(prefix="pano3d-probe-"), "precision_probe.json")
os.environ.setdefault("PANO3D_PRECISION_CACHE", _PROBE_CACHE)

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(autouse=True)
def _seed_everything():
    import numpy as np
    import torch

    torch.manual_seed(0)
    np.random.seed(0)
    yield


@pytest.fixture
def fixtures_dir() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def env(tmp_path_factory):
    """Tiny models and frames for the CLI reliability tests (`support.reliability_cases.Env`)."""
    from support.reliability_cases import make_env

    return make_env(tmp_path_factory.mktemp("reliability"))


def pytest_terminal_summary(terminalreporter):
    """A visible section when the viewer's browser tests were skipped (no Chromium here)."""
    from support.skip_notes import browser_skip_note

    lines = browser_skip_note(terminalreporter.stats.get("skipped", []))
    if lines:
        terminalreporter.section("browser tests not run", yellow=True, bold=True)
        for line in lines:
            terminalreporter.write_line(line, yellow=True)
