"""The one clean-up of predicted geometry, for every model kind, whole-sequence or streamed.

1. Non-finite pixels (a NaN / inf coordinate, confidence or depth): coordinates, depth and
   confidence set to 0 (confidence 0 is below every export threshold). Per frame, so a stream can
   do it chunk by chunk.
2. Far points: farther than `FAR_FACTOR` scene radii from the median point of the sequence
   (`pano3d.geometry.outliers.scene_sphere` of the usable points of ALL frames) keep their
   coordinates and get confidence 0. The sphere needs the whole sequence: `predict` computes it on
   its arrays, `predict --stream` gathers the same point sample from its frame files
   (`SphereSample`) and drops far points in its finishing pass; both give the same sphere.

The notes (what was dropped) are worded here, once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pano3d.errors import NonFiniteError
from pano3d.geometry.outliers import FAR_FACTOR, scene_sample_index, scene_sphere


@dataclass
class CleanGeometry:
    """points (n, H, W, 3) float32, confidence (n, H, W) float32, depth (n, H, W) float32 or None,
    dropped: how many pixels were non-finite (now zeroed)."""

    points: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray | None
    dropped: int


def drop_non_finite(points: np.ndarray, confidence: np.ndarray, depth: np.ndarray | None) -> CleanGeometry:
    """Zero the coordinates, depth and confidence of every non-finite pixel (step 1, any frames)."""
    bad = ~(np.isfinite(points).all(axis=-1) & np.isfinite(confidence))
    if depth is not None:
        bad |= ~np.isfinite(depth)
    if bad.any():
        points, confidence = points.copy(), confidence.copy()
        points[bad], confidence[bad] = 0.0, 0.0
        if depth is not None:
            depth = depth.copy()
            depth[bad] = 0.0
    return CleanGeometry(points, confidence, depth, int(bad.sum()))


def non_finite_note(count: int) -> str:
    return f"{count} pixel(s) had a non-finite 3D point or confidence and were dropped"


def far_note(count: int) -> str:
    return f"{count} point(s) farther than {FAR_FACTOR:g} scene radii from the median point were dropped"


def check_some_finite(dropped: int, total: int) -> None:
    if total and dropped == total:
        raise NonFiniteError(
            "the model produced no finite 3D point (all NaN/inf); the checkpoint is corrupt or its "
            "training diverged: use another model"
        )


def usable(confidence: np.ndarray) -> np.ndarray:
    """The pixels that define the scene after step 1: confidence > 0 (confidence is >= 1 otherwise)."""
    return confidence > 0


def far_mask(points: np.ndarray, keep: np.ndarray, sphere: tuple[np.ndarray, float]) -> np.ndarray:
    """(…, 3) points, (…) usable mask -> (…) bool: usable and farther than FAR_FACTOR radii."""
    centre, radius = sphere
    distance = np.linalg.norm(points.astype(np.float64) - centre, axis=-1)
    return keep & (distance > FAR_FACTOR * radius)


def clean_sequence(
    points: np.ndarray, confidence: np.ndarray, depth: np.ndarray | None, notes: list[str]
) -> CleanGeometry:
    """Steps 1 and 2 on a whole sequence held in memory; appends the notes."""
    clean = drop_non_finite(points, confidence, depth)
    check_some_finite(clean.dropped, confidence.size)
    if clean.dropped:
        notes.append(non_finite_note(clean.dropped))
    keep = usable(clean.confidence)
    far = far_mask(clean.points, keep, scene_sphere(clean.points[keep]))
    if far.any():  # kept in the arrays, never exported: confidence 0
        clean.confidence = clean.confidence.copy()
        clean.confidence[far] = 0.0
        notes.append(far_note(int(far.sum())))
    return clean


@dataclass
class SphereSample:
    """The scene sphere of a stream, equal to `scene_sphere` of its whole sequence: `count` every
    frame's usable points (first pass), then `gather` them frame by frame in the same order
    (second pass) and read `sphere()`."""

    counts: list[int] = field(default_factory=list)
    _chosen: np.ndarray | None = None  # sorted flat indices of the sample, None: every point
    _started: bool = False
    _offset: int = 0
    _parts: list[np.ndarray] = field(default_factory=list)

    def count(self, confidence: np.ndarray) -> None:
        """confidence (H, W) of one frame after step 1."""
        self.counts.append(int(usable(confidence).sum()))

    def gather(self, points: np.ndarray, confidence: np.ndarray) -> None:
        """The next frame's (H, W, 3) points and (H, W) confidence, in `count` order."""
        if not self._started:
            index = scene_sample_index(sum(self.counts))
            self._chosen = None if index is None else np.sort(index)
            self._started = True
        xyz = points[usable(confidence)]
        start, self._offset = self._offset, self._offset + len(xyz)
        if self._chosen is not None:
            lo, hi = np.searchsorted(self._chosen, [start, self._offset])
            xyz = xyz[self._chosen[lo:hi] - start]
        self._parts.append(xyz)

    def sphere(self) -> tuple[np.ndarray, float]:
        xyz = np.concatenate(self._parts) if self._parts else np.zeros((0, 3), np.float32)
        return scene_sphere(xyz)
