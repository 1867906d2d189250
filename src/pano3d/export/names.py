"""Safe, unique file stems for frames (frame names come from user files and may contain anything)."""

from __future__ import annotations

import re
from pathlib import PurePath

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def frame_file_stems(frame_names: list[str]) -> list[str]:
    """One file stem per frame: extension dropped, only [A-Za-z0-9._-], unique, never hidden or empty."""
    stems: list[str] = []
    used: set[str] = set()
    for index, name in enumerate(frame_names):
        stem = (
            _UNSAFE.sub("_", PurePath(str(name).replace("\\", "/")).stem).strip("._") or f"frame_{index:05d}"
        )
        candidate, suffix = stem, 1
        while candidate.lower() in used:
            candidate = f"{stem}_{suffix}"
            suffix += 1
        used.add(candidate.lower())
        stems.append(candidate)
    return stems
