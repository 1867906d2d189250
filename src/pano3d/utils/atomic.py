"""Atomic file and folder writes: write to a temporary path in the same folder, then rename.

A crash or Ctrl-C leaves either the previous content or nothing, never a half-written file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pano3d.errors import UserError

# errors the user can fix (space, quota, permissions, read-only media): a UserError, not a crash
_USER_FIXABLE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG}


def _user_error_for(exc: BaseException, path: Path) -> UserError | None:
    if isinstance(exc, OSError) and not isinstance(exc, UserError) and exc.errno in _USER_FIXABLE_ERRNOS:
        space = exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
        hint = "free some disk space" if space else "check the permissions"
        return UserError(
            f"cannot write {path}: {exc.strerror or exc}; {hint} or choose another output location"
        )
    return None


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def follow_umask(path: Path, directory: bool) -> None:
    """Give `path` the mode a plain open() / mkdir() would (tempfile makes 0600 files, 0700 folders)."""
    path.chmod((0o777 if directory else 0o666) & ~_umask())


def check_writable_dir(folder: Path, hint: str = "choose another with -o") -> None:
    """Create `folder` (and its parents) if needed; a `UserError` ending in `hint` if that fails or
    the folder is not writable."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {folder}: {exc.strerror}; {hint}") from None
    if not os.access(folder, os.W_OK):
        raise UserError(f"output folder {folder} is not writable; {hint}")


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary file path next to `path`; on success it is renamed onto `path`."""
    path = Path(path)
    if path.exists() and not path.is_file():  # a folder, a device such as /dev/full, a FIFO
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise UserError(f"output {path} is {kind}; give the path of a file to (over)write")
    check_writable_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        follow_umask(tmp_path, directory=False)
        os.replace(tmp_path, path)
    except BaseException as exc:
        tmp_path.unlink(missing_ok=True)
        user_error = _user_error_for(exc, path)
        if user_error is not None:
            raise user_error from None
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise UserError(f"cannot write {path}: {exc.strerror}") from None


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary folder next to `path`; on success it replaces `path` as a whole.

    If `path` already exists it is moved aside and deleted only after the new folder is in place,
    so readers see either the old complete folder or the new complete one.
    """
    path = Path(path)
    _refuse_a_file(path)  # checked before any work, and again before the swap
    check_writable_dir(path.parent)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield tmp
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        user_error = _user_error_for(exc, path)
        if user_error is not None:
            raise user_error from None
        raise
    follow_umask(tmp, directory=True)
    old = None
    if path.exists():
        if not path.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
            raise UserError(f"output path {path} exists and is not a folder")
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _refuse_a_file(path: Path) -> None:
    if path.exists() and not path.is_dir():
        raise UserError(f"output path {path} exists and is not a folder; choose another output folder")


def check_replaceable_dir(
    path: str | Path,
    markers: tuple[str, ...],
    what: str,
    keep: tuple[str | Path, ...] = (),
    ours: frozenset[str] | None = None,
    overwrite: bool = False,
) -> None:
    """Refuse (UserError) to replace `path` as a whole when that would delete files that are not ours.

    `atomic_dir` deletes the previous folder: fine for an earlier output (it holds one of `markers`,
    e.g. predictions.npz), not for the user's photos, home folder or source checkpoint. Refused: an
    existing non-empty folder with none of `markers`, and any folder that holds a path in `keep`
    (the inputs). With `ours` (the names this kind of output consists of), an earlier output that
    also holds anything else (the user's notes, `pano3d query` results) is refused unless `overwrite`.
    """
    path = Path(path)
    _refuse_a_file(path)
    if not path.is_dir():
        return
    resolved = path.resolve()
    for item in keep:
        item_path = Path(item).resolve()
        if item_path == resolved or resolved in item_path.parents:
            raise UserError(
                f"output folder {path} contains the input {item}; writing it would delete the input: "
                "choose another output folder"
            )
    if any(path.iterdir()) and not any((path / marker).exists() for marker in markers):
        raise UserError(
            f"output folder {path} already exists, is not empty and is not {what} (no {markers[0]}); "
            "refusing to replace it and delete its files: choose a new or empty folder"
        )
    if ours is None or overwrite:
        return
    foreign = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir() if p.name not in ours)
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise UserError(
            f"output folder {path} holds files this run would delete ({shown}); pass --overwrite to "
            "replace the whole folder, or choose another output folder"
        )
