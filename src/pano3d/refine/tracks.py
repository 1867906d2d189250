"""Feature tracks: verified pairwise matches joined into multi-view tracks (union-find).

A node is (frame, keypoint); every verified match joins two nodes. A connected component is a track.
A track that holds two keypoints of one frame is ambiguous and dropped, as are tracks of one frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass
class Tracks:
    """M observations of T tracks: track (M,) in [0, T), frame (M,), keypoint (M,) index into that
    frame's keypoints, xy (M, 2) pixels (pano3d convention); sorted by track, then frame."""

    track: np.ndarray
    frame: np.ndarray
    keypoint: np.ndarray
    xy: np.ndarray

    @property
    def num_tracks(self) -> int:
        return int(self.track.max()) + 1 if len(self.track) else 0

    def subset(self, keep: np.ndarray) -> tuple[Tracks, np.ndarray]:
        """Observations `keep` (M,) bool; tracks left with fewer than two frames are dropped and the
        rest renumbered. Returns (tracks, (T',) the old id of each new track)."""
        track, frame, keypoint, xy = self.track[keep], self.frame[keep], self.keypoint[keep], self.xy[keep]
        counts = np.bincount(track, minlength=self.num_tracks)
        ok = counts[track] >= 2
        old, renumbered = np.unique(track[ok], return_inverse=True)
        return Tracks(renumbered.astype(np.int64), frame[ok], keypoint[ok], xy[ok]), old


def build_tracks(keypoints: list[np.ndarray], pair_matches: dict[tuple[int, int], np.ndarray]) -> Tracks:
    """keypoints: per frame (K_i, 2); pair_matches: (i, j) -> (M, 2) verified keypoint indices."""
    offsets = np.concatenate([[0], np.cumsum([len(k) for k in keypoints])]).astype(np.int64)
    total = int(offsets[-1])
    rows, cols = [], []
    for (i, j), m in pair_matches.items():
        if len(m):
            rows.append(offsets[i] + m[:, 0])
            cols.append(offsets[j] + m[:, 1])
    empty = Tracks(*(np.zeros(0, np.int64) for _ in range(3)), np.zeros((0, 2)))
    if not rows:
        return empty
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(total, total))
    _, label = connected_components(graph, directed=False)
    used = np.unique(np.concatenate([r, c]))
    frame = np.searchsorted(offsets, used, side="right") - 1
    track = label[used]
    size = np.bincount(track)
    # frames per track: count distinct (track, frame)
    per_frame = np.unique(track * len(keypoints) + frame)
    distinct = np.bincount(per_frame // len(keypoints), minlength=len(size))
    ok = (size[track] == distinct[track]) & (size[track] >= 2)
    used, frame, track = used[ok], frame[ok], track[ok]
    if not len(used):
        return empty
    _, track = np.unique(track, return_inverse=True)
    order = np.lexsort((frame, track))
    used, frame, track = used[order], frame[order], track[order]
    keypoint = used - offsets[frame]
    xy = np.concatenate([np.asarray(k, np.float64).reshape(-1, 2) for k in keypoints])[used]
    return Tracks(track.astype(np.int64), frame.astype(np.int64), keypoint.astype(np.int64), xy)
