import io
import json
import struct

import numpy as np
import pytest
import trimesh

from pano3d.export.colors import instance_colors
from pano3d.export.frustums import frustum_segments
from pano3d.export.glb import OPENCV_TO_GLTF, recolored_glb, scene_glb_bytes
from pano3d.export.pointcloud import point_cloud
from support.export_support import FRAMES, make_prediction


def test_glb_points_and_frustums_reread_with_trimesh():
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    colors = instance_colors(cloud.instance)
    data = scene_glb_bytes(cloud.xyz, colors, pred.camera_poses, pred.intrinsics, (32, 40), 0.2)
    scene = trimesh.load(io.BytesIO(data), file_type="glb")
    points = scene.geometry["points"]
    assert isinstance(points, trimesh.PointCloud)
    np.testing.assert_allclose(points.vertices, cloud.xyz, rtol=1e-6)
    np.testing.assert_array_equal(points.colors[:, :3], colors)
    transform, _ = scene.graph["points"]
    np.testing.assert_allclose(transform, OPENCV_TO_GLTF)
    cameras = [name for name in scene.geometry if name.startswith("camera_")]
    assert len(cameras) == FRAMES
    # frustum apex is the camera centre
    frustum = scene.geometry["camera_0001"]
    assert np.isclose(
        np.linalg.norm(frustum.vertices - pred.camera_poses[1, :3, 3], axis=1), 0, atol=1e-5
    ).any()


def test_frustum_corners_project_to_image_corners():
    pred = make_prediction()
    segments = frustum_segments(pred.camera_poses, pred.intrinsics, (32, 40), depth=1.0)
    pose, K = pred.camera_poses[2].astype(np.float64), pred.intrinsics[2].astype(np.float64)
    corner = segments[2, 0, 1]
    cam = np.linalg.inv(pose) @ np.append(corner, 1.0)
    uv = (K @ cam[:3])[:2] / cam[2]
    np.testing.assert_allclose(uv, [-0.5, -0.5], atol=1e-4)
    assert np.isclose(cam[2], 1.0)


def _chunks(glb: bytes) -> tuple[dict, bytes]:
    (json_length,) = struct.unpack_from("<I", glb, 12)
    (bin_length,) = struct.unpack_from("<I", glb, 20 + json_length)
    assert struct.unpack_from("<4sII", glb, 0) == (b"glTF", 2, len(glb))
    return json.loads(glb[20 : 20 + json_length]), glb[28 + json_length : 28 + json_length + bin_length]


def test_recolored_glb_equals_a_fresh_export_with_those_colours():
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    args = (pred.camera_poses, pred.intrinsics, (32, 40), 0.2)
    rgb = scene_glb_bytes(cloud.xyz, cloud.rgb, *args)
    other = instance_colors(cloud.instance)
    assert not np.array_equal(other, cloud.rgb)
    recolored, fresh = recolored_glb(rgb, other), scene_glb_bytes(cloud.xyz, other, *args)
    assert len(recolored) % 4 == 0
    assert _chunks(recolored) == _chunks(fresh)  # same glTF tree (min / max included), same buffer
    scene = trimesh.load(io.BytesIO(recolored), file_type="glb")
    np.testing.assert_array_equal(scene.geometry["points"].colors[:, :3], other)


def test_recolored_glb_refuses_a_colour_count_that_does_not_match():
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    rgb = scene_glb_bytes(cloud.xyz, cloud.rgb, pred.camera_poses, pred.intrinsics, (32, 40), 0.2)
    with pytest.raises(ValueError, match="COLOR_0"):
        recolored_glb(rgb, cloud.rgb[:-1])
