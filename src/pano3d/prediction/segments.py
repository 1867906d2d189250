"""Geometry of panoptic segments: point counts and robust axis-aligned boxes in the world frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pano3d.geometry.outliers import robust_box
from pano3d.prediction.record import Segment


def segment_geometry(segments: list[Segment], point_instance: np.ndarray, xyz: np.ndarray) -> list[Segment]:
    """Fill point_count / box_min / box_max from a point cloud: point_instance (P,), xyz (P, 3).

    Boxes span percentiles of each segment's points (`robust_box`), so a few outliers that any
    model can produce do not stretch them.
    """
    result = []
    order = np.argsort(point_instance, kind="stable")
    sorted_ids = point_instance[order]
    for segment in segments:
        lo, hi = np.searchsorted(sorted_ids, [segment.id, segment.id + 1])
        if hi == lo:
            result.append(replace(segment, point_count=0, box_min=None, box_max=None))
            continue
        box_min, box_max = robust_box(xyz[order[lo:hi]])
        result.append(replace(segment, point_count=int(hi - lo), box_min=box_min, box_max=box_max))
    return result
