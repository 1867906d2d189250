"""The prediction record: what inference produces and export, eval and query consume.

`Prediction` (with `Segment`) holds numpy arrays only and reads / writes `predictions.npz`
without pickle. It depends on nothing above `geometry/`, `text/` and `errors`: inference builds
it, `pano3d.export` writes it, `pano3d.eval` scores it.
"""

from pano3d.prediction.record import (
    DEFAULT_MIN_CONFIDENCE,
    FORMAT_VERSION,
    NPZ_NAME,
    Prediction,
    Segment,
    kept_points,
    resolve_min_confidence,
)

__all__ = [
    "DEFAULT_MIN_CONFIDENCE",
    "FORMAT_VERSION",
    "NPZ_NAME",
    "Prediction",
    "Segment",
    "kept_points",
    "resolve_min_confidence",
]
