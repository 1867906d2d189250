import json

import numpy as np
import pytest
import torch

from pano3d.data.real.scannetpp import ScanNetPPConfig, decode_panoptic, scannetpp_scenes
from pano3d.errors import UserError
from support.real_data_fixtures import pose, write_scannetpp_scene


@pytest.mark.parametrize("device", ["dslr", "iphone"])
def test_scannetpp_sample(tmp_path, device):
    write_scannetpp_scene(tmp_path / "pp", device=device)
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(device=device, frame_step=1))
    assert scene.frame_ids == [0, 1, 2]  # the 4th frame is marked is_bad
    sample = scene.read([2, 0])
    assert sample["images"].shape == (2, 3, 8, 12)
    assert torch.allclose(sample["images"][0], torch.full((3, 8, 12), 80 / 255), atol=3 / 255)  # by name
    assert torch.allclose(sample["depth"], torch.full((2, 8, 12), 2.0))  # upsampled from 6×4
    # calibration is for 24×16, images are 12×8: K is rescaled with the pixel-centre convention
    expected_k = torch.tensor([[15.0, 0, 5.5], [0, 15.0, 3.5], [0, 0, 1]])
    assert torch.allclose(sample["intrinsics"][0], expected_k)
    # OpenGL camera axes (y up, z back) become OpenCV (y down, z forward)
    expected_pose = torch.from_numpy(pose(2) @ np.diag([1.0, -1, -1, 1])).float()
    assert torch.allclose(sample["camera_poses"][0], expected_pose)
    names = sample["class_names"]
    assert len(names) == 100 and names[2] == "floor" and names[3] == "table"
    semantic, instance = sample["semantic"][0], sample["instance"][0]
    assert (semantic[0] == -1).all() and (instance[0] == 0).all()
    assert (semantic[1:, :6] == 2).all() and (semantic[1:, 6:] == 3).all()
    assert (instance[1:, 6:] == 5).all() and (instance[:, :6] == 0).all()
    assert sample["thing_classes"][3] and not sample["thing_classes"][2]


def test_default_frame_step_and_missing_layout(tmp_path):
    write_scannetpp_scene(tmp_path / "pp")
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig())
    assert scene.frame_ids == [0]  # every 20th
    with pytest.raises(UserError, match="no ScanNet\\+\\+ scenes with iphone/nerfstudio"):
        scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(device="iphone"))


def test_bad_transforms_are_user_errors(tmp_path):
    root = write_scannetpp_scene(tmp_path / "pp")
    path = root / "dslr" / "nerfstudio" / "transforms_undistorted.json"
    meta = json.loads(path.read_text())
    del meta["fl_x"]
    path.write_text(json.dumps(meta))
    (scene,) = scannetpp_scenes(tmp_path / "pp", ScanNetPPConfig(frame_step=1))
    with pytest.raises(UserError, match="'fl_x' missing"):
        scene.read([0])


def test_decode_panoptic_ignores_ids_beyond_the_class_list():
    rgb = np.array([[[3, 5, 0], [99, 0, 1], [100, 0, 0]]], dtype=np.uint8)
    semantic, instance = decode_panoptic(rgb, 100)
    assert semantic.tolist() == [[3, 99, -1]]
    assert instance.tolist() == [[5, 256, 0]]
