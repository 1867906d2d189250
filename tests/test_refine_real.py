"""`pano3d.refine` on a real photo pair nobody here made: the Middlebury 2014 "Motorcycle" pair
that scikit-image ships with its ground-truth disparity (rectified: the right camera is the left
one moved along its +x axis; focal 994.978 px, principal points 31.086 px apart in x).

The "model" is the true depth (from the disparity) on cameras far off in the way the shipped
model's are: focal 40 % short and the baseline 90 degrees off (along the left camera's y axis).
COLMAP's incremental mapper builds nothing from two frames here, so this covers the two-view
start (`pano3d.refine.mapping.two_view_start`); two views cannot tell the focal, so it stays.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pycolmap")
skimage_data = pytest.importorskip("skimage.data")

from pano3d.prediction import Prediction  # noqa: E402
from pano3d.refine import RefineOptions, refine_prediction  # noqa: E402

FOCAL, CX, CY, DOFFS, BASELINE = 994.978, 311.193, 254.877, 31.086, 0.193001
SCALE = 4  # the prediction's grid: the photos down-sized 4x (185 x 125), like a model's output


def baseline_direction_error(poses: np.ndarray) -> float:
    """Degrees between the right camera's centre seen from the left camera and its +x axis."""
    right = poses[0, :3, :3].T @ (poses[1, :3, 3] - poses[0, :3, 3])
    return float(np.degrees(np.arccos(np.clip(right[0] / np.linalg.norm(right), -1.0, 1.0))))


@pytest.fixture(scope="module")
def stereo():
    left, right, disparity = skimage_data.stereo_motorcycle()
    return left, right, disparity


def far_off_prediction(left, right, disparity) -> Prediction:
    height, width = left.shape[0] // SCALE, left.shape[1] // SCALE
    grid = np.s_[SCALE // 2 :: SCALE, SCALE // 2 :: SCALE]
    d = disparity[grid][:height, :width]
    depth0 = np.where(np.isfinite(d), FOCAL * BASELINE / (d + DOFFS), 0.0)
    focal = 0.6 * FOCAL / SCALE
    K = np.array([[focal, 0, (CX + 0.5) / SCALE - 0.5], [0, focal, (CY + 0.5) / SCALE - 0.5], [0, 0, 1]])
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, 1, 3] = BASELINE  # 90 degrees off: the model says the right camera is below the left
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / focal, (v - K[1, 2]) / focal, np.ones_like(u)], -1)
    # the left view's points, and the same depth for the right view (its own geometry is not needed
    # to start from: the refinement measures the cameras on the photos)
    points = np.stack([rays * depth0[..., None], rays * depth0[..., None] + poses[1, :3, 3]])
    confidence = np.where(depth0 > 0, 5.0, 0.0)[None].repeat(2, 0)
    images = np.stack([im[grid][:height, :width] for im in (left, right)])
    return Prediction(
        images=images,
        points=points.astype(np.float32),
        confidence=confidence.astype(np.float32),
        camera_poses=poses.astype(np.float32),
        intrinsics=np.stack([K, K]).astype(np.float32),
        semantic=np.zeros((2, height, width), np.int32),
        instance=np.zeros((2, height, width), np.int32),
        segments=[],
        class_names=["thing"],
        is_thing=np.array([True]),
        frame_names=["left", "right"],
        depth=np.stack([depth0, depth0]).astype(np.float32),
    )


def test_stereo_pair_far_off_cameras_get_the_baseline_direction(stereo):
    left, right, disparity = stereo
    prediction = far_off_prediction(left, right, disparity)
    assert baseline_direction_error(prediction.camera_poses.astype(np.float64)) > 85.0
    out, report = refine_prediction(prediction, RefineOptions(matcher="sift"), [left, right])
    assert report.refined, report.reason
    assert report.registered == 2 and report.error_after < report.error_before
    assert baseline_direction_error(out.camera_poses.astype(np.float64)) < 2.0
    # two views cannot tell the focal: it stays the model's
    np.testing.assert_allclose(report.focal_change, 1.0, atol=0.02)
