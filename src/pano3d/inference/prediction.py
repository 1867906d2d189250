"""Public import path of the prediction record (docs/api.md); it lives in `pano3d.prediction`."""

from pano3d.prediction import DEFAULT_MIN_CONFIDENCE, FORMAT_VERSION, NPZ_NAME, Prediction, Segment

__all__ = ["DEFAULT_MIN_CONFIDENCE", "FORMAT_VERSION", "NPZ_NAME", "Prediction", "Segment"]
