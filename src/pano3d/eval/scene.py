"""Evaluation inputs (`SceneGroundTruth`, `ScenePrediction`), pixel lifting and frame selection.

Conventions (shared with `pano3d.data` sample dicts and `pano3d.inference.Prediction`): poses are 4x4
camera-to-world, OpenCV axes; intrinsics are 3x3 in integer pixel coordinates (pixel (u, v) has its
centre at (u, v)); depth in metres, 0 = invalid; semantic ids are ids of the scene's class set, -1 (or any
id outside the set) = ignore; instance ids are >= 1, 0 = none, consistent across the frames of a scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pano3d.geometry.arrays import nearest_resize, scale_intrinsics

FrameSelection = Literal["all", "linspace", "uniform200_first20"]


@dataclass
class SceneGroundTruth:
    """GT of one scene with N frames of size H x W and an optional labelled mesh of V vertices.

    depth (N, H, W) m; intrinsics (N, 3, 3); poses (N, 4, 4) c2w; semantic (N, H, W) int class id
    (-1 = ignore); instance (N, H, W) int (0 = none); mesh_vertices (V, 3); vertex_semantic (V,);
    vertex_instance (V,); class_ids / class_names (C,); thing_ids: the class ids that have instances.
    """

    name: str
    depth: np.ndarray
    intrinsics: np.ndarray
    poses: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    class_ids: tuple[int, ...]
    class_names: tuple[str, ...]
    thing_ids: tuple[int, ...]
    mesh_vertices: np.ndarray | None = None
    vertex_semantic: np.ndarray | None = None
    vertex_instance: np.ndarray | None = None
    frame_names: tuple[str, ...] = ()

    @property
    def stuff_ids(self) -> tuple[int, ...]:
        return tuple(c for c in self.class_ids if c not in set(self.thing_ids))

    def subset(self, frames: np.ndarray) -> SceneGroundTruth:
        """The same scene restricted to frame indices `frames` (M,)."""
        frames = np.asarray(frames, np.int64)
        names = tuple(self.frame_names[i] for i in frames) if self.frame_names else ()
        return SceneGroundTruth(
            self.name, self.depth[frames], self.intrinsics[frames], self.poses[frames], self.semantic[frames],
            self.instance[frames], self.class_ids, self.class_names, self.thing_ids, self.mesh_vertices,
            self.vertex_semantic, self.vertex_instance, names,
        )  # fmt: skip


@dataclass
class ScenePrediction:
    """Predictions for the N frames of a `SceneGroundTruth` (same order), at resolution h x w.

    class_probs (N, h, w, C) per-frame class probabilities over the GT class set (channel c = class_ids[c])
    or semantic (N, h, w) class ids; mask_probs (K, N, h', w') per-query mask probabilities in [0, 1],
    query_scores (K,), query_classes (K,) class ids; instance (N, h, w) panoptic segment ids (0 = none,
    consistent across frames); points (N, h, w, 3) predicted 3D points (any similarity frame);
    confidence (N, h, w); depth (N, h, w) predicted depth (any scale); camera_poses (N, 4, 4)
    predicted c2w (the frame of `points`); intrinsics (N, 3, 3) predicted K on the h x w grid.
    refinement: what `--refine` did to the prediction (`RefineReport.to_dict()`), or None.
    """

    class_probs: np.ndarray | None = None
    semantic: np.ndarray | None = None
    mask_probs: np.ndarray | None = None
    query_scores: np.ndarray | None = None
    query_classes: np.ndarray | None = None
    instance: np.ndarray | None = None
    points: np.ndarray | None = None
    confidence: np.ndarray | None = None
    depth: np.ndarray | None = None
    camera_poses: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    refinement: dict | None = None

    def subset(self, frames: np.ndarray) -> ScenePrediction:
        """The same prediction restricted to frame indices `frames` (M,) (queries keep all K)."""
        frames = np.asarray(frames, np.int64)

        def take(values, axis=0):
            return None if values is None else np.take(np.asarray(values), frames, axis=axis)

        return ScenePrediction(
            class_probs=take(self.class_probs), semantic=take(self.semantic),
            mask_probs=take(self.mask_probs, 1), query_scores=self.query_scores,
            query_classes=self.query_classes, instance=take(self.instance),
            points=take(self.points), confidence=take(self.confidence), depth=take(self.depth),
            camera_poses=take(self.camera_poses), intrinsics=take(self.intrinsics),
            refinement=self.refinement,
        )  # fmt: skip

    @property
    def size(self) -> tuple[int, int] | None:
        """(h, w) of the per-pixel geometry (points, else depth), or None."""
        for values in (self.points, self.depth):
            if values is not None:
                return tuple(np.asarray(values).shape[1:3])
        return None

    def semantic_ids(self, class_ids: tuple[int, ...]) -> np.ndarray | None:
        """(N, h, w) predicted class ids: `semantic`, else the arg-max of `class_probs`."""
        if self.semantic is not None:
            return np.asarray(self.semantic, np.int64)
        if self.class_probs is not None:
            return np.asarray(class_ids, np.int64)[np.asarray(self.class_probs).argmax(axis=-1)]
        return None


def select_frames(num_frames: int, mode: FrameSelection = "all", count: int = 20) -> np.ndarray:
    """Indices of the evaluated frames, ascending.

    all: every frame. linspace: `count` uniformly spaced frames (np.linspace over [0, N-1], rounded; used
    for the memory / keyframes). uniform200_first20: the paper's ablation protocol: uniformly sample 200
    frames (linspace as above), then keep the first `count` (20) of them.
    """
    if num_frames <= 0:
        return np.zeros(0, np.int64)
    if mode == "all":
        return np.arange(num_frames)
    if mode == "linspace":
        return np.unique(np.round(np.linspace(0, num_frames - 1, min(count, num_frames))).astype(np.int64))
    if mode == "uniform200_first20":
        sampled = np.unique(np.round(np.linspace(0, num_frames - 1, min(200, num_frames))).astype(np.int64))
        return sampled[:count]
    raise ValueError(f"unknown frame selection {mode!r}; use all, linspace or uniform200_first20")


def depth_at_resolution(gt: SceneGroundTruth, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """GT depth sampled (nearest) on an (h, w) grid and the matching intrinsics: ((N, h, w), (N, 3, 3))."""
    if tuple(gt.depth.shape[1:]) == tuple(size):
        return np.asarray(gt.depth, np.float64), np.asarray(gt.intrinsics, np.float64)
    depth = nearest_resize(np.asarray(gt.depth, np.float64), size, axis=1)
    return depth, scale_intrinsics(gt.intrinsics, gt.depth.shape[1:], size)
