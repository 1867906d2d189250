"""Same seed -> identical bytes on disk; output independent of the number of workers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pano3d.cli.main import main
from pano3d.data.synth.generate import generate_scene
from pano3d.data.synth.writer import generate_dataset


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_arrays_different_seed_different():
    a = generate_scene(seed=7, frames=3, size=(32, 24))
    b = generate_scene(seed=7, frames=3, size=(32, 24))
    c = generate_scene(seed=8, frames=3, size=(32, 24))
    for key in ("images", "depth", "intrinsics", "camera_poses", "semantic", "instance"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert not np.array_equal(a.images, c.images)


def test_cli_twice_gives_identical_bytes(tmp_path):
    args = ["--scenes", "1", "--frames", "2", "--size", "32x24", "--seed", "5", "--quiet"]
    assert main(["synth", str(tmp_path / "a"), *args]) == 0
    assert main(["synth", str(tmp_path / "b"), *args]) == 0
    a, b = folder_bytes(tmp_path / "a"), folder_bytes(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 10
    assert all(a[k] == b[k] for k in a)


def test_rewrite_replaces_folder_atomically(tmp_path):
    def run():
        generate_dataset(tmp_path, scenes=1, frames=2, size=(16, 12), seed=1, mesh=False, progress=False)

    run()
    (tmp_path / "scene_0000" / "stale.txt").write_text("old")
    run()
    assert not (tmp_path / "scene_0000" / "stale.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["scene_0000"]  # no temporary folders left


@pytest.mark.slow
def test_parallel_workers_give_the_same_bytes(tmp_path):
    for name, workers in (("serial", 1), ("parallel", 2)):
        out = tmp_path / name
        generate_dataset(
            out, scenes=2, frames=2, size=(24, 16), seed=2, workers=workers, mesh=False, progress=False
        )
    assert folder_bytes(tmp_path / "serial") == folder_bytes(tmp_path / "parallel")
