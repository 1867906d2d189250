"""A small JSON cache of precision-probe results, one entry per machine + software + model shape.

Where: `$PANO3D_PRECISION_CACHE` (a file path; `off` disables caching), else
`$XDG_CACHE_HOME/pano3d/precision_probe.json`, else `~/.cache/pano3d/precision_probe.json`.
A missing, unreadable or corrupt file is treated as empty and rewritten; a cache that cannot be
written is skipped (the run still works, it only probes again next time). Writes go to a temporary
file that is then renamed, so a concurrent reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

ENV = "PANO3D_PRECISION_CACHE"
MAX_ENTRIES = 64  # oldest entries are dropped beyond this


def cache_path() -> Path | None:
    """The cache file, or None when caching is turned off."""
    override = os.environ.get(ENV)
    if override is not None:
        return None if override.strip().lower() in ("", "off", "0", "none") else Path(override)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pano3d" / "precision_probe.json"


def cache_key(parts: dict) -> str:
    """A stable key for `parts` (JSON-serialisable: CPU flags, torch version, shapes ...)."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def load_entry(key: str) -> dict | None:
    """The cached entry for `key`, or None (no cache, no entry, or an entry of the wrong form)."""
    path = cache_path()
    if path is None:
        return None
    entry = _read(path).get(key)
    return entry if isinstance(entry, dict) else None


def store_entry(key: str, entry: dict) -> bool:
    """Add / replace `key`; True when written. Never raises on I/O errors."""
    path = cache_path()
    if path is None:
        return False
    data = _read(path)
    data.pop(key, None)
    data[key] = entry
    while len(data) > MAX_ENTRIES:
        data.pop(next(iter(data)))
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".precision_probe.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as handle:
            json.dump(data, handle, indent=1, sort_keys=True)
        os.replace(tmp, path)
        return True
    except OSError:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        return False
