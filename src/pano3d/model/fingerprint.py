"""A model folder's fingerprint: one SHA-256 over the names and bytes of every file in it.

    model_folder_hash("pano3d-synth-small")  # -> "sha256:3f1c..." (a name or a folder)

Recorded in evaluation reports, so a number can be traced to the exact weights and config that gave
it. Files are visited in sorted order of their path relative to the folder (hidden files and
`__pycache__` skipped); each contributes its relative path, its size and its bytes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from pano3d.model.io import resolve_model_path

_CHUNK = 1 << 20


def _files(folder: Path) -> list[Path]:
    return sorted(
        (p for p in folder.rglob("*") if p.is_file()
         and not any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(folder).parts)),
        key=lambda p: p.relative_to(folder).as_posix(),
    )  # fmt: skip


def folder_hash(folder: str | Path) -> str:
    """"sha256:<hex>" of the files under `folder` (module doc)."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in _files(folder):
        name = path.relative_to(folder).as_posix().encode("utf-8")
        digest.update(len(name).to_bytes(8, "little") + name + path.stat().st_size.to_bytes(8, "little"))
        with path.open("rb") as handle:
            while chunk := handle.read(_CHUNK):
                digest.update(chunk)
    return "sha256:" + digest.hexdigest()


def model_folder_hash(name_or_path: str | Path) -> str:
    """`folder_hash` of a model given by folder or shipped name (`resolve_model_path`)."""
    return folder_hash(resolve_model_path(name_or_path))
