"""Helpers shared by the real-data readers (`pano3d.data.real.frames`)."""

from __future__ import annotations

import numpy as np
import pytest

from pano3d.classes import load_class_set
from pano3d.data.real.frames import RealScene, scene_folders
from pano3d.errors import UserError


def test_scene_folders_lists_accepted_subfolders_or_exactly_the_named_ones(tmp_path):
    for name in ("scene_b", "scene_a", "other"):
        (tmp_path / name).mkdir()
    (tmp_path / "scene_file").write_text("")
    keep = lambda p: p.name.startswith("scene")  # noqa: E731
    assert [p.name for p in scene_folders(tmp_path, "X", None, keep)] == ["scene_a", "scene_b"]
    named = scene_folders(tmp_path, "X", ["other", "absent"], keep)
    assert named == [tmp_path / "other", tmp_path / "absent"]
    with pytest.raises(UserError, match="X folder .* does not exist"):
        scene_folders(tmp_path / "absent", "X", None, keep)


class _TwoFrames(RealScene):
    def __init__(self):
        self.name = "toy"
        self.class_set = load_class_set("synth")

    def read_frame(self, frame_id):
        semantic = np.array([[-1, 0], [6, 7]])  # ignore, stuff (wall), two thing classes
        return self.frame(
            np.full((2, 2, 3), frame_id, np.uint8), np.ones((2, 2), np.float32), np.eye(3), np.eye(4),
            semantic, np.array([[5, 6], [7, 8]]),
        )  # fmt: skip


def test_real_scene_reads_frames_in_order_and_keeps_thing_instances_only():
    scene = _TwoFrames()
    sample = scene.read([1, 0])
    assert sample["frame_ids"] == [1, 0] and sample["scene"] == "toy"
    assert sample["images"][:, 0, 0, 0].tolist() == pytest.approx([1 / 255, 0.0])
    np.testing.assert_array_equal(scene.read_frame(0)["instance"], [[0, 0], [7, 8]])
    with pytest.raises(UserError, match="toy: no frames requested"):
        scene.read([])
