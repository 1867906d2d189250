import numpy as np
import pytest
import torch

from pano3d.data.real.hypersim import HypersimConfig, distance_to_depth, hypersim_scenes, standard_intrinsics
from pano3d.errors import UserError

pytest.importorskip("h5py")

from support.real_data_fixtures import write_hypersim_scene  # noqa: E402


def test_hypersim_sample(tmp_path):
    write_hypersim_scene(tmp_path / "hs")
    (scene,) = hypersim_scenes(tmp_path / "hs", HypersimConfig())
    assert scene.name == "ai_001_001_cam_00" and scene.frame_ids == [0, 2]
    sample = scene.read([2])
    assert sample["images"].shape == (1, 3, 8, 12)
    depth = sample["depth"][0]
    assert float(depth[0, 0]) == 0.0  # NaN distance -> invalid
    assert torch.allclose(depth.flatten()[1:], torch.tensor(3.0), atol=3e-3)  # float16 storage
    pose = sample["camera_poses"][0]
    assert torch.allclose(pose[:3, 3], torch.tensor([2.0, 0, 0]))  # 4 asset units × 0.5 m
    assert torch.allclose(pose[:3, :3], torch.diag(torch.tensor([1.0, -1, -1])))
    names = sample["class_names"]
    assert len(names) == 40
    semantic, instance = sample["semantic"][0], sample["instance"][0]
    assert (semantic[:-1, :6] == names.index("wall")).all()
    assert (semantic[:-1, 6:] == names.index("chair")).all()
    assert (semantic[-1] == -1).all()
    assert (instance[:-1, 6:] == 1).all() and (instance[:, :6] == 0).all() and (instance[-1] == 0).all()


def test_distance_to_depth_on_the_optical_axis_and_off_it():
    k = standard_intrinsics(3, 3)
    depth = distance_to_depth(np.full((3, 3), 2.0), k)
    assert depth[1, 1] == pytest.approx(2.0)
    assert depth[0, 0] < 2.0


def test_missing_layout(tmp_path):
    (tmp_path / "hs" / "empty").mkdir(parents=True)
    with pytest.raises(UserError, match="no HyperSim trajectories"):
        hypersim_scenes(tmp_path / "hs", HypersimConfig())
