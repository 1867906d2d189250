"""Provenance of what pano3d writes for others to use: the source commit, repository-relative
paths and a content hash of a folder. The one helper every script and report uses.

    commit = source_commit()                      # "3f2a...", refuses a tree with uncommitted changes
    commit = source_commit(allow_uncommitted=True)  # "3f2a...+uncommitted" instead of refusing
    repo_relative("/abs/repo/data/x")             # "data/x" (paths outside: "../runs/x")
    folder_hash("src/pano3d/weights/pano3d-synth-small")   # "sha256:..." of names + contents

Shipped folders (the embedded model, phase checkpoints kept in git) are built from committed code
only: `source_commit` raises `UncommittedSourceError` (a `UserError`) when `git status` lists
changes, so the commit a folder records is the code that built it.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from pathlib import Path

from pano3d.errors import UserError

UNKNOWN = "unknown"
DIRTY_SUFFIX = "+uncommitted"
_CHUNK = 1 << 20


class UncommittedSourceError(UserError):
    """The repository has uncommitted changes where a committed source is required."""


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return done.stdout


def repo_root(start: str | Path | None = None) -> Path | None:
    """The git work tree holding `start` (default: this package's source), or None outside git."""
    here = Path(start) if start is not None else Path(__file__).resolve().parent
    out = _git(["rev-parse", "--show-toplevel"], here if here.is_dir() else here.parent)
    return Path(out.strip()) if out and out.strip() else None


def uncommitted_files(root: str | Path) -> list[str]:
    """Paths `git status --porcelain` lists (changed, staged or untracked and not ignored)."""
    out = _git(["status", "--porcelain"], Path(root)) or ""
    return [line[3:] for line in out.splitlines() if line.strip()]


def source_commit(root: str | Path | None = None, allow_uncommitted: bool = False) -> str:
    """The HEAD commit of the repository at `root` (default: this package's).

    A tree with uncommitted changes raises `UncommittedSourceError` unless `allow_uncommitted`,
    which marks the commit with "+uncommitted". "unknown" outside a git checkout.
    """
    root = Path(root) if root is not None else repo_root()
    head = _git(["rev-parse", "HEAD"], root) if root is not None else None
    if not head or not head.strip():
        return UNKNOWN
    dirty = uncommitted_files(root)
    if dirty and not allow_uncommitted:
        shown = ", ".join(dirty[:5]) + (f" and {len(dirty) - 5} more" if len(dirty) > 5 else "")
        raise UncommittedSourceError(
            f"{root} has uncommitted changes ({shown}); commit them first so the folder records "
            "the code that built it"
        )
    return head.strip() + (DIRTY_SUFFIX if dirty else "")


def repo_relative(path: str | Path, root: str | Path | None = None) -> str:
    """`path` relative to the repository (posix separators; "../x" for paths beside it), so a
    record names no machine's absolute layout. Without a repository: the path as given."""
    root = Path(root) if root is not None else repo_root()
    if root is None:
        return Path(path).as_posix()
    absolute = Path(path).expanduser().resolve()
    return Path(os.path.relpath(absolute, Path(root).resolve())).as_posix()


def folder_hash(path: str | Path) -> str:
    """"sha256:<hex>" over every file under `path` (sorted relative names, sizes and bytes; hidden
    files and `__pycache__` skipped): two folders hash equal exactly when they hold the same files
    with the same contents."""
    folder = Path(path)
    if not folder.is_dir():
        raise UserError(f"{folder} is not a folder")
    digest = hashlib.sha256()
    files = sorted(
        (p for p in folder.rglob("*") if p.is_file()
         and not any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(folder).parts)),
        key=lambda p: p.relative_to(folder).as_posix(),
    )  # fmt: skip
    for file in files:
        name = file.relative_to(folder).as_posix().encode()
        digest.update(len(name).to_bytes(8, "little") + name + file.stat().st_size.to_bytes(8, "little"))
        with file.open("rb") as handle:
            while chunk := handle.read(_CHUNK):
                digest.update(chunk)
    return "sha256:" + digest.hexdigest()
