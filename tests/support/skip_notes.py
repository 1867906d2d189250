"""The end-of-run note for tests that were skipped for a missing system tool (the README's test
command must not skip the viewer's browser tests silently)."""

from __future__ import annotations

from collections.abc import Iterable

BROWSER_MARK = "chromium"
BROWSER_SETUP = (
    "install Chromium (Debian / Ubuntu: `apt-get install chromium`, giving /usr/bin/chromium) and "
    "websocket-client (in the `dev` extra), then re-run; `.ci/run` installs both"
)


def browser_skip_note(skipped: Iterable) -> list[str]:
    """Lines naming the skipped `@pytest.mark.chromium` tests (reports of the skipped outcome),
    their skip reason and what to install; [] when none was skipped."""
    names, reasons = [], []
    for report in skipped:
        if BROWSER_MARK not in getattr(report, "keywords", {}):
            continue
        names.append(report.nodeid)
        longrepr = getattr(report, "longrepr", None)
        reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
        reason = reason.removeprefix("Skipped: ")
        if reason not in reasons:
            reasons.append(reason)
    if not names:
        return []
    return [
        f"{len(names)} viewer test(s) in a headless browser were SKIPPED: {'; '.join(reasons)}",
        f"to run them: {BROWSER_SETUP}",
        *(f"  skipped: {name}" for name in names),
    ]
