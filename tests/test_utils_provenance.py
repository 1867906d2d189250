"""The one provenance helper: commit of committed code only, repository-relative paths, folder hash."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from pano3d.errors import UserError
from pano3d.utils.provenance import (
    UncommittedSourceError,
    folder_hash,
    repo_relative,
    source_commit,
)


def _git(root: Path, *args: str) -> str:
    who = ["-c", "user.name=t", "-c", "user.email=t@t"]
    return subprocess.run(["git", *who, *args], cwd=root, check=True, capture_output=True, text=True).stdout


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    root.mkdir()
    _git(root, "init", "-q")
    (root / "a.txt").write_text("a\n")
    _git(root, "add", "a.txt")
    _git(root, "commit", "-q", "-m", "first")
    return root


def test_commit_of_a_clean_tree(repo: Path) -> None:
    assert source_commit(repo) == _git(repo, "rev-parse", "HEAD").strip()


def test_uncommitted_changes_are_refused_or_flagged(repo: Path) -> None:
    (repo / "a.txt").write_text("changed\n")
    with pytest.raises(UncommittedSourceError, match="a.txt"):
        source_commit(repo)
    assert issubclass(UncommittedSourceError, UserError)
    assert source_commit(repo, allow_uncommitted=True).endswith("+uncommitted")
    _git(repo, "checkout", "a.txt")
    (repo / "new.py").write_text("x = 1\n")  # an untracked file is uncommitted code too
    with pytest.raises(UncommittedSourceError, match="new.py"):
        source_commit(repo)


def test_outside_git_is_unknown(tmp_path: Path) -> None:
    assert source_commit(tmp_path) == "unknown"


def test_paths_relative_to_the_repository(repo: Path, tmp_path: Path) -> None:
    assert repo_relative(repo / "data" / "pool", repo) == "data/pool"
    assert repo_relative(tmp_path / "runs" / "x", repo) == "../runs/x"
    assert not repo_relative(tmp_path / "runs", repo).startswith("/")


def test_folder_hash_sees_names_and_contents(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for folder in (a, b):
        (folder / "sub").mkdir(parents=True)
        (folder / "config.json").write_text("{}")
        (folder / "sub" / "w.bin").write_bytes(b"\x00\x01")
    assert folder_hash(a) == folder_hash(b)
    assert folder_hash(a).startswith("sha256:") and len(folder_hash(a)) == 7 + 64
    (b / "sub" / "w.bin").write_bytes(b"\x00\x02")
    assert folder_hash(a) != folder_hash(b)
    (b / "sub" / "w.bin").write_bytes(b"\x00\x01")
    (b / "sub" / "w.bin").rename(b / "sub" / "v.bin")
    assert folder_hash(a) != folder_hash(b)
    with pytest.raises(UserError):
        folder_hash(tmp_path / "missing")
