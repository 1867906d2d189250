"""Atomic writes follow the umask; earlier outputs holding the user's files are not replaced."""

from __future__ import annotations

import os
import stat

import pytest

from pano3d.errors import UserError
from pano3d.utils.atomic import atomic_dir, atomic_write_text, check_replaceable_dir


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_outputs_follow_the_umask(tmp_path, umask_022):
    """Issue 15: the output folder was 0700 and its files 0600 (tempfile's modes)."""
    with atomic_dir(tmp_path / "out") as tmp:
        (tmp / "points.ply").write_bytes(b"x")
    atomic_write_text(tmp_path / "out" / "viewer.html", "<html>")
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "out" / "viewer.html").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "out" / "points.ply").stat().st_mode) == 0o644
    os.umask(0o077)
    atomic_write_text(tmp_path / "private.txt", "x")
    assert stat.S_IMODE((tmp_path / "private.txt").stat().st_mode) == 0o600


def test_an_earlier_output_with_user_files_needs_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "predictions.npz").write_bytes(b"")
    ours = frozenset({"predictions.npz", "points.ply"})
    check_replaceable_dir(out, ("predictions.npz",), "an output", ours=ours)  # only ours: fine
    (out / "query").mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match=r"notes.txt, query/.*--overwrite"):
        check_replaceable_dir(out, ("predictions.npz",), "an output", ours=ours)
    check_replaceable_dir(out, ("predictions.npz",), "an output", ours=ours, overwrite=True)
