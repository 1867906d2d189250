"""A prediction of the Middlebury 2014 "Motorcycle" stereo pair scored against its ground truth.

scikit-image ships the pair down-sampled by 4 with its GT disparity and calibration (focal 994.978
px, baseline 193.001 mm, disparity offset 31.086 px: depth = f B / (d + offset)).
`stereo_scores(prediction, disparity, photo_width)` gives:
- the left view's depth AbsRel and delta < 1.25 (percent), with the median scaling and clipping
  of the IGGT protocol (`pano3d.eval.depth.per_view_depth_metrics`, valid GT pixels, GT resized to
  the prediction's grid; the right view's GT is not shipped);
- the focal of each view (the predicted intrinsics, back at the photo's width) against 994.978;
- the angle between the predicted relative camera translation and the true one (the rectified
  pair's baseline is along the left camera's +x axis).
"""

from __future__ import annotations

import math

import numpy as np

from pano3d.eval.depth import per_view_depth_metrics
from pano3d.geometry.arrays import nearest_resize
from pano3d.prediction import Prediction

FOCAL_PX, BASELINE_MM, DISPARITY_OFFSET_PX = 994.978, 193.001, 31.086


def disparity_to_depth(disparity: np.ndarray) -> np.ndarray:
    """(H, W) GT disparity [px] -> depth [m]; NaN where the disparity is not finite."""
    depth = FOCAL_PX * BASELINE_MM / 1000.0 / (np.asarray(disparity, np.float64) + DISPARITY_OFFSET_PX)
    return np.where(np.isfinite(depth), depth, np.nan)


def stereo_scores(pred: Prediction, disparity: np.ndarray, photo_width: int) -> dict:
    """The scores of a two-view prediction (left, right) of the pair; see the module doc."""
    height, width = pred.confidence.shape[1:]
    gt = nearest_resize(disparity_to_depth(disparity), (height, width))
    depth = per_view_depth_metrics(np.nan_to_num(gt, nan=0.0)[None], pred.depth[:1])  # own-camera depth
    focal = [float(k[0, 0]) * photo_width / width for k in pred.intrinsics]
    left_to_right = np.linalg.inv(pred.camera_poses[0]) @ pred.camera_poses[1]
    t = left_to_right[:3, 3]
    angle = math.degrees(math.acos(float(np.clip(t[0] / max(np.linalg.norm(t), 1e-12), -1.0, 1.0))))
    return {
        "left_view_depth_abs_rel_percent": depth.abs_rel,
        "left_view_depth_delta_1.25_percent": depth.delta_125,
        "focal_px_at_photo_width": focal,
        "focal_px_true": FOCAL_PX,
        "baseline_direction_error_deg": angle,
        "prediction_size": [height, width],
    }
