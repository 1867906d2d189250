import numpy as np
import pytest
import torch

from pano3d.data.real.hypersim import (
    HypersimConfig,
    distance_to_depth,
    hypersim_scenes,
    read_hdf5,
    standard_intrinsics,
)
from pano3d.data.real.hypersim_cameras import (
    GL_TO_CV,
    camera_table,
    intrinsics_from_projection,
    projection_matrix,
    scene_camera,
)
from pano3d.errors import UserError
from pano3d.geometry.arrays import lift_depth

# a tilt-shift scene: skew 16 px, principal point 237 px off centre, optical axis tilted by 16°
NON_STANDARD = "ai_019_007"



def test_packaged_table_has_every_scene_and_the_standard_camera():
    table = camera_table()
    assert len(table) == 482
    k, r = intrinsics_from_projection(projection_matrix(table["ai_001_001"]), 768, 1024)
    np.testing.assert_allclose(k, standard_intrinsics(768, 1024), atol=1e-5)
    np.testing.assert_allclose(r, np.eye(3), atol=1e-9)
    k, r = scene_camera(NON_STANDARD, 768, 1024)
    assert abs(k[0, 1]) > 15 and abs(k[0, 2] - 511.5) > 200
    assert np.degrees(np.arccos((np.trace(r) - 1) / 2)) > 15


def test_rays_equal_the_toolkit_ray_casting_for_every_scene():
    """Our K, R give, for every published scene, the rays of the toolkit's `M_cam_from_uv` (an independent
    column of the CSV) at the pixel centres of its ray-casting example."""
    height, width = 768, 1024
    cols, rows = np.meshgrid([0, 511, 1023], [0, 383, 767])
    uv = np.stack([-1 + (2 * cols + 1) / width, 1 - (2 * rows + 1) / height, np.ones(cols.shape)], -1)
    pixels = np.stack([cols, rows, np.ones(cols.shape)], -1).reshape(-1, 3)
    for name, row in camera_table().items():
        k, r = intrinsics_from_projection(projection_matrix(row), height, width)
        m = np.array([[float(row[f"M_cam_from_uv_{i}{j}"]) for j in range(3)] for i in range(3)])
        toolkit = (uv.reshape(-1, 3) @ m.T) @ GL_TO_CV  # OpenGL -> OpenCV camera axes
        ours = pixels @ np.linalg.inv(k).T @ r  # rays of the rotated camera, in the nominal camera frame
        cosine = np.sum(ours * toolkit, -1) / np.linalg.norm(ours, axis=-1) / np.linalg.norm(toolkit, axis=-1)
        assert np.all(cosine > 1 - 1e-12), name


def test_hypersim_sample(tmp_path):
    from support.real_data_fixtures import write_hypersim_scene

    pytest.importorskip("h5py")
    write_hypersim_scene(tmp_path / "hs")
    (scene,) = hypersim_scenes(tmp_path / "hs", HypersimConfig())
    assert scene.name == "ai_001_001_cam_00" and scene.frame_ids == [0, 2]
    sample = scene.read([2])
    assert sample["images"].shape == (1, 3, 12, 16)
    depth = sample["depth"][0]
    assert float(depth[0, 0]) == 0.0  # NaN distance -> invalid
    assert torch.allclose(depth.flatten()[1:], torch.tensor(3.0), atol=3e-3)  # float16 storage
    pose = sample["camera_poses"][0]
    assert torch.allclose(pose[:3, 3], torch.tensor([2.0, 0, 0]))  # 4 asset units × 0.5 m
    assert torch.allclose(pose[:3, :3], torch.diag(torch.tensor([1.0, -1, -1])))
    names = sample["class_names"]
    assert len(names) == 40
    semantic, instance = sample["semantic"][0], sample["instance"][0]
    assert (semantic[:-1, :8] == names.index("wall")).all()
    assert (semantic[:-1, 8:] == names.index("chair")).all()
    assert (semantic[-1] == -1).all()
    assert (instance[:-1, 8:] == 1).all() and (instance[:, :8] == 0).all() and (instance[-1] == 0).all()


def test_non_standard_camera_scene_lifts_onto_the_wall(tmp_path):
    """A tilt-shift scene written with the toolkit's ray casting: depth, K and pose from the reader put every
    pixel on the wall (world z = -3 m), to float16 depth precision; the standard camera would not."""
    from support.real_data_fixtures import write_hypersim_scene

    pytest.importorskip("h5py")
    yaw = np.radians(10.0)
    orientation = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    write_hypersim_scene(tmp_path / "hs", name=NON_STANDARD, orientation=orientation)
    (scene,) = hypersim_scenes(tmp_path / "hs", HypersimConfig(frame_step=1))
    sample = scene.read([1])
    k = sample["intrinsics"].numpy().astype(np.float64)
    depth = sample["depth"].numpy().astype(np.float64)
    pose = sample["camera_poses"].numpy().astype(np.float64)
    assert abs(k[0, 0, 1]) > 0.1  # the skew survives the resize to 12 x 16
    points = lift_depth(depth, k, pose)[depth > 0]
    assert len(points) == 12 * 16 - 1
    np.testing.assert_allclose(points[:, 2], -3.0, atol=3e-3)
    # the former reader: standard K, no axis rotation
    distance = read_hdf5(scene.geometry_dir / "frame.0001.depth_meters.hdf5").astype(np.float64)
    k_std = standard_intrinsics(12, 16)
    old = lift_depth(distance_to_depth(distance, k_std)[None], k_std[None], scene.pose(1)[None])[depth > 0]
    assert np.abs(old[:, 2] + 3.0).max() > 0.1  # 0.18 m off the wall at 3 m


def test_distance_to_depth_on_the_optical_axis_and_off_it():
    k = standard_intrinsics(3, 3)
    depth = distance_to_depth(np.full((3, 3), 2.0), k)
    assert depth[1, 1] == pytest.approx(2.0)
    assert depth[0, 0] < 2.0


def test_unknown_scene_and_wrong_aspect(tmp_path):
    with pytest.warns(UserWarning, match="standard 60"):
        k, r = scene_camera("my_render", 12, 16)
    np.testing.assert_allclose(k, standard_intrinsics(12, 16))
    with pytest.raises(UserError, match="aspect"):
        scene_camera("ai_001_001", 8, 12)


def test_missing_layout(tmp_path):
    (tmp_path / "hs" / "empty").mkdir(parents=True)
    with pytest.raises(UserError, match="no HyperSim trajectories"):
        hypersim_scenes(tmp_path / "hs", HypersimConfig())
