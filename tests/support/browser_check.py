"""The one rule for browser tests: skip (with the reason) when the headless Chromium or a Python
package they need is missing, but fail under CI, which must provide them."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"


def require_browser(packages: dict[str, str], what: str) -> None:
    """packages: importable module -> how to install it; what: the thing left untested."""
    missing = None
    if not Path(CHROMIUM).exists():
        missing = f"{CHROMIUM} not installed (apt-get install chromium)"
    else:
        missing = next(
            (f"{module} not installed ({hint})" for module, hint in packages.items()
             if importlib.util.find_spec(module) is None),
            None,
        )  # fmt: skip
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"{missing}; CI must provide it for the {what} test")
        pytest.skip(f"{missing} - the {what} is not tested in a browser")
