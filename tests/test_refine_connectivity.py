"""`pano3d.refine.connectivity`: only the largest group of frames tied by shared tracks registers."""

from __future__ import annotations

import numpy as np

from pano3d.refine.connectivity import registered_frames, shared_tracks
from pano3d.refine.sparse import SparseScene
from pano3d.refine.tracks import Tracks


def scene_of(groups: list[tuple[list[int], int]], frames: int) -> SparseScene:
    """groups: (frames, number of tracks); every track of a group is seen by each of its frames."""
    track, frame = [], []
    t = 0
    for group, count in groups:
        for _ in range(count):
            track += [t] * len(group)
            frame += group
            t += 1
    tracks = Tracks(np.array(track), np.array(frame), np.arange(len(track)), np.zeros((len(track), 2)))
    return SparseScene(
        np.tile(np.eye(3), (frames, 1, 1)), np.tile(np.eye(4), (frames, 1, 1)), tracks,
        np.zeros((t, 3)), np.ones(frames, bool),
    )  # fmt: skip


def test_a_group_that_shares_no_tracks_with_the_rest_is_not_registered():
    scene = scene_of([([0, 1, 2], 30), ([3, 4], 30)], frames=6)
    inliers = np.ones(len(scene.tracks.track), bool)
    np.testing.assert_array_equal(
        registered_frames(scene, inliers, min_points=20), [True, True, True, False, False, False]
    )
    shared = shared_tracks(scene, inliers)
    assert shared[0, 1] == 30 and shared[0, 3] == 0 and shared[3, 4] == 30


def test_a_weak_link_does_not_tie_two_groups_and_outliers_do_not_count():
    linked = scene_of([([0, 1], 30), ([2, 3], 40), ([1, 2], 30)], frames=4)
    inliers = np.ones(len(linked.tracks.track), bool)
    assert registered_frames(linked, inliers, min_points=20).all()  # tied through 30 tracks of (1, 2)
    weak = scene_of([([0, 1], 30), ([2, 3], 40), ([1, 2], 10)], frames=4)
    registered = registered_frames(weak, np.ones(len(weak.tracks.track), bool), min_points=20)
    np.testing.assert_array_equal(registered, [False, False, True, True])  # the better-observed group
    outliers = np.ones(len(linked.tracks.track), bool)
    outliers[140:] = False  # the (1, 2) tracks' observations are outliers
    np.testing.assert_array_equal(registered_frames(linked, outliers, 20), [False, False, True, True])
