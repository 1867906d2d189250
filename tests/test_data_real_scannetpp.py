import json

import numpy as np
import pytest
import torch

from pano3d.data.real.scannetpp import ScanNetPPConfig, decode_panoptic, scannetpp_scenes
from pano3d.data.real.scannetpp_layouts import load_obj_ids, nerfstudio_pose, read_colmap_poses
from pano3d.errors import UserError
from support.real_data_fixtures import (
    _yaw,
    nerfstudio_transform,
    pose,
    write_panst3r_scene,
    write_scannetpp_scene,
    write_scannetpp_toolkit_scene,
)


def _check_labels(sample, rows=slice(1, None)):
    names = sample["class_names"]
    assert len(names) == 100 and names[2] == "floor" and names[3] == "table"
    semantic, instance = sample["semantic"][0], sample["instance"][0]
    width = semantic.shape[1]
    assert (semantic[0] == -1).all() and (instance[0] == 0).all()
    assert (semantic[rows, : width // 2] == 2).all() and (semantic[rows, width // 2 :] == 3).all()
    assert (instance[:, : width // 2] == 0).all()  # floor is stuff: no instance
    assert sample["thing_classes"][3] and not sample["thing_classes"][2]
    return semantic, instance


@pytest.mark.parametrize("device", ["dslr", "iphone"])
def test_nerfstudio_layout(tmp_path, device):
    write_scannetpp_scene(tmp_path / "pp", device=device)
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(device=device, frame_step=1))
    assert scene.frame_ids == [0, 1, 2]  # the 4th frame is marked is_bad
    sample = scene.read([2, 0])
    assert sample["images"].shape == (2, 3, 8, 12)
    assert torch.allclose(sample["images"][0], torch.full((3, 8, 12), 80 / 255), atol=3 / 255)  # by name
    assert torch.allclose(sample["depth"], torch.full((2, 8, 12), 2.0))  # upsampled from 6×4
    # COLMAP / nerfstudio cx = w / 2 is the centre; at half the 24×16 calibration our centre is (5.5, 3.5)
    expected_k = torch.tensor([[15.0, 0, 5.5], [0, 15.0, 3.5], [0, 0, 1]])
    assert torch.allclose(sample["intrinsics"][0], expected_k)
    # the nerfstudio export's OpenGL axes and swapped world are undone: the pose is back in the mesh frame
    assert torch.allclose(sample["camera_poses"][0], torch.from_numpy(pose(2)).float(), atol=1e-6)
    _, instance = _check_labels(sample)
    assert (instance[1:, 6:] == 5).all()


def test_nerfstudio_pose_inverts_the_toolkit_conversion():
    c2w = pose(1) @ _yaw(0.7)
    np.testing.assert_allclose(nerfstudio_pose(nerfstudio_transform(c2w)), c2w, atol=1e-12)


def test_panst3r_layout(tmp_path):
    write_panst3r_scene(tmp_path / "p3")
    (scene,) = scannetpp_scenes(tmp_path / "p3", ScanNetPPConfig(layout="panst3r", frame_step=1))
    assert scene.frame_ids == [0, 1]  # the DSLR frames; the iPhone one with device iphone
    sample = scene.read([1])
    assert sample["images"].shape == (1, 3, 9, 12)
    assert torch.allclose(sample["depth"], torch.full((1, 9, 12), 1.251))
    assert torch.allclose(sample["intrinsics"][0], torch.tensor([[10.0, 0, 5.5], [0, 10.0, 4.0], [0, 0, 1]]))
    assert torch.allclose(sample["camera_poses"][0], torch.from_numpy(pose(1)).float())
    _, instance = _check_labels(sample)
    assert (instance[1:, 6:] == 5).all()
    (iphone,) = scannetpp_scenes(tmp_path / "p3", ScanNetPPConfig(device="iphone", layout="panst3r"))
    assert len(iphone.frame_ids) == 1


@pytest.mark.parametrize("with_png", [True, False])
def test_official_toolkit_iphone_layout(tmp_path, with_png):
    write_scannetpp_toolkit_scene(tmp_path / "data", tmp_path / "sem", with_semantics_png=with_png)
    cfg = ScanNetPPConfig(device="iphone", layout="toolkit", semantics_root=tmp_path / "sem", frame_step=1)
    (scene,) = scannetpp_scenes(tmp_path / "data", cfg)
    assert scene.frame_ids == [0, 1]  # images with semantics_2d outputs (every 2nd here)
    sample = scene.read([1])
    assert sample["images"].shape == (1, 3, 12, 16)
    assert torch.allclose(sample["depth"], torch.full((1, 12, 16), 1.8))
    assert torch.allclose(sample["intrinsics"][0], torch.tensor([[20.0, 0, 7.5], [0, 21.0, 5.5], [0, 0, 1]]))
    expected = torch.from_numpy(pose(2) @ _yaw(0.4)).float()  # images.txt holds world-to-camera
    assert torch.allclose(sample["camera_poses"][0], expected, atol=1e-6)
    semantic, instance = _check_labels(sample, rows=slice(1, -1))
    assert (semantic[-1, :2] == -1).all()  # object 9 "spaceship" is no top-100 class
    assert (instance[1:, 8:] == 7).all()  # the table's objectId


def test_toolkit_errors(tmp_path):
    write_scannetpp_toolkit_scene(tmp_path / "data", tmp_path / "sem")
    with pytest.raises(UserError, match="semantics_root"):
        scannetpp_scenes(tmp_path / "data", ScanNetPPConfig(device="iphone", layout="toolkit"))[0].read([0])
    with pytest.raises(UserError, match="iPhone data only"):
        scannetpp_scenes(tmp_path / "data", ScanNetPPConfig(layout="toolkit"))
    bad = tmp_path / "evil.pth"
    torch.save({"x": object()}, bad)
    with pytest.raises(UserError, match="not an object-id array"):
        load_obj_ids(bad)
    images = tmp_path / "data" / "0a5c013435" / "iphone" / "colmap" / "images.txt"
    images.write_text("1 1 0 0 0 0 0\n\n")
    with pytest.raises(UserError, match="not a COLMAP images.txt line"):
        read_colmap_poses(images)


def test_default_frame_step_and_missing_layout(tmp_path):
    write_scannetpp_scene(tmp_path / "pp")
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig())
    assert scene.frame_ids == [0]  # every 20th
    with pytest.raises(UserError, match="no ScanNet\\+\\+ scenes with iphone/nerfstudio"):
        scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(device="iphone"))
    with pytest.raises(UserError, match="scene_metadata.npz"):
        scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(layout="panst3r"))


def test_bad_transforms_are_user_errors(tmp_path):
    root = write_scannetpp_scene(tmp_path / "pp")
    path = root / "dslr" / "nerfstudio" / "transforms_undistorted.json"
    meta = json.loads(path.read_text())
    del meta["fl_x"]
    path.write_text(json.dumps(meta))
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(frame_step=1))
    with pytest.raises(UserError, match="'fl_x' missing"):
        scene.read([0])


def test_decode_panoptic_ignores_id_zero_and_ids_beyond_the_class_list():
    rgb = np.array([[[3, 5, 0], [99, 0, 1], [100, 0, 0], [0, 0, 0], [0, 1, 0]]], dtype=np.uint8)
    semantic, instance = decode_panoptic(rgb, 100)
    assert semantic.tolist() == [[3, 99, -1, -1, 0]]  # id 0 = no annotation; id 256 = class 0, object 1
    assert instance.tolist() == [[5, 256, 0, 0, 1]]
