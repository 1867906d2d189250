"""Oracle substitutions (`pano3d.eval.oracle`): GT cameras / depth / both before the lifting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pano3d.eval.oracle import apply_oracle
from pano3d.eval.protocols import cameras_scene, iggt_scene
from pano3d.eval.report import cameras_metrics, iggt_metrics
from pano3d.geometry.arrays import lift_depth
from test_eval_protocols import make_plane_scene, perfect_prediction

SCALE = 0.5  # the prediction's own scale: every predicted length is half the GT one


def corrupted(gt, cameras: bool, depth: bool, seed: int = 0):
    """A prediction at scale SCALE whose cameras (poses and focal) and / or depths are wrong."""
    rng = np.random.default_rng(seed)
    poses = np.array(gt.poses, np.float64, copy=True)
    intrinsics = np.array(gt.intrinsics, np.float64, copy=True)
    pred_depth = np.array(gt.depth, np.float64, copy=True)
    if cameras:
        turns = Rotation.from_rotvec(rng.normal(scale=0.3, size=(len(poses), 3))).as_matrix()
        poses[:, :3, :3] = poses[:, :3, :3] @ turns
        poses[:, :3, 3] += rng.normal(scale=0.3, size=(len(poses), 3))
        intrinsics[:, :2, :2] *= 1.3
    if depth:
        pred_depth *= rng.uniform(0.7, 1.3, size=pred_depth.shape)
    poses[:, :3, 3] *= SCALE
    pred_depth *= SCALE
    base = perfect_prediction(gt)
    return replace(base, depth=pred_depth, camera_poses=poses, intrinsics=intrinsics,
                   points=lift_depth(pred_depth, intrinsics, poses))  # fmt: skip


def gt_points(gt):
    return lift_depth(gt.depth, gt.intrinsics, gt.poses)


@pytest.mark.parametrize(
    "wrong_cameras, wrong_depth, exact_with",
    [(True, False, ("cameras", "geometry")), (False, True, ("depth", "geometry")),
     (True, True, ("geometry",))],  # fmt: skip
)
def test_each_oracle_repairs_exactly_what_it_replaces(wrong_cameras, wrong_depth, exact_with):
    gt = make_plane_scene(frames=4)
    pred = corrupted(gt, wrong_cameras, wrong_depth)
    assert not np.allclose(pred.points, gt_points(gt), atol=1e-3)
    for kind in ("cameras", "depth", "geometry"):
        fixed = apply_oracle(gt, pred, kind)
        exact = np.allclose(fixed.points, gt_points(gt), atol=1e-6)
        assert exact == (kind in exact_with), kind
        # the network's outputs are untouched
        assert fixed.class_probs is pred.class_probs and fixed.mask_probs is pred.mask_probs


def test_oracles_move_the_voxel_and_camera_metrics_only_where_they_should():
    gt = make_plane_scene(frames=4)
    pred = corrupted(gt, cameras=True, depth=False)
    before = iggt_metrics([iggt_scene(gt, pred)], {"names": list(gt.class_names)})
    after = iggt_metrics([iggt_scene(gt, apply_oracle(gt, pred, "cameras"))], {"names": list(gt.class_names)})
    assert after["miou3d_voxel"] == pytest.approx(1.0) and before["miou3d_voxel"] < 0.9
    cams = cameras_metrics([cameras_scene(gt, pred)], {})
    cams_oracle = cameras_metrics([cameras_scene(gt, apply_oracle(gt, pred, "cameras"))], {})
    depth_oracle = cameras_metrics([cameras_scene(gt, apply_oracle(gt, pred, "depth"))], {})
    assert cams_oracle["rra_5"] == 100.0 and cams_oracle["focal_error_percent"] == pytest.approx(0.0)
    assert cams["rra_5"] < 100.0 and depth_oracle["rra_5"] == cams["rra_5"]  # depth leaves the cameras
    assert depth_oracle["focal_error_percent"] == pytest.approx(30.0)


def test_depth_oracle_keeps_the_predicted_depth_where_gt_has_none_and_needs_the_geometry():
    gt = make_plane_scene(frames=3)
    gt.depth[0, :4] = 0.0  # GT holes
    pred = corrupted(gt, cameras=False, depth=True)
    fixed = apply_oracle(gt, pred, "depth")
    scale = np.median(gt.depth[gt.depth > 0] / pred.depth[gt.depth > 0])
    np.testing.assert_allclose(fixed.depth[0, :4], pred.depth[0, :4] * scale)
    np.testing.assert_allclose(fixed.depth[gt.depth > 0], gt.depth[gt.depth > 0])
    with pytest.raises(ValueError, match="intrinsics"):
        apply_oracle(gt, replace(pred, intrinsics=None), "depth")
    with pytest.raises(ValueError, match="unknown oracle"):
        apply_oracle(gt, pred, "labels")


def test_unite_lifted_with_predicted_points_sees_the_geometry_and_the_geometry_oracle_undoes_it():
    from pano3d.eval.protocols import UniteOptions, unite_scene
    from pano3d.eval.report import unite_metrics

    gt = make_plane_scene(frames=4)
    classes = {"names": list(gt.class_names), "ids": list(gt.class_ids), "thing_ids": list(gt.thing_ids)}
    pred = corrupted(gt, cameras=True, depth=True)
    exact = UniteOptions(downsample_voxel=None, min_region_size=20)
    predicted = UniteOptions(downsample_voxel=None, min_region_size=20, lift="predicted")
    reference = unite_metrics([unite_scene(gt, pred, exact)], classes)["miou3d"]
    wrong = unite_metrics([unite_scene(gt, pred, predicted)], classes)["miou3d"]
    fixed = apply_oracle(gt, pred, "geometry")
    oracle = unite_metrics([unite_scene(gt, fixed, predicted)], classes)["miou3d"]
    assert reference == pytest.approx(1.0) and wrong < 0.9 and oracle == pytest.approx(reference)
