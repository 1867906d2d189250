"""Geometry of panoptic segments: point counts and axis-aligned boxes in the world frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pano3d.prediction.record import Segment


def segment_geometry(segments: list[Segment], point_instance: np.ndarray, xyz: np.ndarray) -> list[Segment]:
    """Fill point_count / box_min / box_max from a point cloud: point_instance (P,), xyz (P, 3)."""
    result = []
    order = np.argsort(point_instance, kind="stable")
    sorted_ids = point_instance[order]
    for segment in segments:
        lo, hi = np.searchsorted(sorted_ids, [segment.id, segment.id + 1])
        if hi == lo:
            result.append(replace(segment, point_count=0, box_min=None, box_max=None))
            continue
        pts = xyz[order[lo:hi]]
        result.append(
            replace(
                segment,
                point_count=int(hi - lo),
                box_min=[float(v) for v in pts.min(axis=0)],
                box_max=[float(v) for v in pts.max(axis=0)],
            )
        )
    return result
