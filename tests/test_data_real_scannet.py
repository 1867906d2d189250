import numpy as np
import pytest
import torch

from pano3d.data.dataset import SequenceDataset
from pano3d.data.real.scannet import ScanNetConfig, scannet_scenes
from pano3d.data.sampler import SequenceSamplerConfig
from pano3d.errors import UserError
from support.real_data_fixtures import (
    RAW_TSV,
    pose,
    write_matrix,
    write_scannet_25k_scene,
    write_scannet_scene,
)


@pytest.fixture
def scannet_root(tmp_path):
    write_scannet_scene(tmp_path / "scannet")
    (tmp_path / "labels.tsv").write_text(RAW_TSV)
    return tmp_path


def test_scannet20_sample_from_raw_ids(scannet_root):
    cfg = ScanNetConfig(label_map_tsv=scannet_root / "labels.tsv", frame_step=1)
    (scene,) = scannet_scenes(scannet_root / "scannet", cfg)
    assert scene.frame_ids == [0, 1, 3, 4, 5]  # frame 2 lost tracking
    sample = scene.read([3, 0])
    assert sample["images"].shape == (2, 3, 6, 8)  # depth resolution
    assert sample["frame_ids"] == [3, 0] and sample["scene"] == "scene0000_00"
    assert torch.allclose(sample["depth"][0], torch.full((6, 8), 1.03))
    assert torch.allclose(sample["intrinsics"][0], torch.tensor([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]]))
    assert torch.allclose(sample["camera_poses"][0], torch.from_numpy(pose(3)).float())
    assert len(sample["class_names"]) == 20
    chair, wall = sample["class_names"].index("chair"), sample["class_names"].index("wall")
    semantic, instance = sample["semantic"][0], sample["instance"][0]
    assert (semantic[:-1, :4] == wall).all() and (semantic[:-1, 4:] == chair).all()
    assert (semantic[-1] == -1).all()  # raw id 40 -> NYU40 otherprop, not a ScanNet20 class
    assert (instance[:-1, 4:] == 2).all() and (instance[:, :4] == 0).all() and (instance[-1] == 0).all()
    assert sample["thing_classes"][chair] and not sample["thing_classes"][wall]


def test_colour_resolution_and_frame_step(scannet_root):
    cfg = ScanNetConfig(label_map_tsv=scannet_root / "labels.tsv", frame_step=2, resolution="color")
    (scene,) = scannet_scenes(scannet_root / "scannet", cfg)
    assert scene.frame_ids == [0, 4]  # 0, 2, 4 kept by the step; 2 has no pose
    sample = scene.read([4])
    assert sample["images"].shape == (1, 3, 12, 16) and sample["depth"].shape == (1, 12, 16)
    assert float(sample["intrinsics"][0, 0, 0]) == 20.0


def test_scannet200_uses_raw_ids_directly(scannet_root):
    (scene,) = scannet_scenes(scannet_root / "scannet", ScanNetConfig(classes="scannet200", frame_step=1))
    sample = scene.read([0])
    names = sample["class_names"]
    assert len(names) == 200
    assert int(sample["semantic"][0, 0, 0]) == names.index("wall")
    assert int(sample["semantic"][0, 0, -1]) == names.index("chair")


def test_label_configuration_errors(scannet_root):
    root = scannet_root / "scannet"
    with pytest.raises(UserError, match="label_map_tsv"):
        scannet_scenes(root, ScanNetConfig())
    with pytest.raises(UserError, match="ScanNet200 needs raw"):
        scannet_scenes(root, ScanNetConfig(classes="scannet200", label_source="nyu40"))
    with pytest.raises(UserError, match="scenes \\['scene0999_00'\\]"):
        scannet_scenes(root, ScanNetConfig(label_source="nyu40"), scene_names=["scene0999_00"])


def test_nyu40_labels_and_bad_files(scannet_root):
    root = scannet_root / "scannet"
    (scene,) = scannet_scenes(root, ScanNetConfig(label_source="nyu40", frame_step=1))
    # as NYU40 ids: 1 wall, 2 floor, 40 otherprop (not in ScanNet20)
    semantic = scene.read([0])["semantic"][0].numpy()
    assert set(np.unique(semantic).tolist()) == {-1, 0, 1}
    write_matrix(root / "scene0000_00" / "pose" / "1.txt", np.eye(3))
    with pytest.raises(UserError, match="1.txt: expected 16 numbers"):
        scene.read([1])


def test_sequence_dataset_over_scannet_is_deterministic(scannet_root):
    scenes = scannet_scenes(scannet_root / "scannet", ScanNetConfig(label_source="nyu40", frame_step=1))
    dataset = SequenceDataset(scenes, SequenceSamplerConfig(num_frames=3, min_stride=1, max_stride=2, seed=4))
    first = dataset[0]
    assert first["images"].shape[0] == 3 and set(first["frame_ids"]) <= {0, 1, 3, 4, 5}
    assert dataset[0]["frame_ids"] == first["frame_ids"]


def test_scannet_frames_25k_layout(tmp_path):
    write_scannet_25k_scene(tmp_path / "25k")
    (scene,) = scannet_scenes(tmp_path / "25k", ScanNetConfig(frame_step=1))  # no TSV: labels are NYU40
    assert scene.layout.name == "frames_25k" and scene.frame_ids == [0, 100, 200]
    sample = scene.read([100])
    assert sample["images"].shape == (1, 3, 6, 8)
    assert torch.allclose(sample["depth"][0], torch.full((6, 8), 1.5))
    assert torch.allclose(sample["intrinsics"][0], torch.tensor([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]]))
    assert torch.allclose(sample["camera_poses"][0], torch.from_numpy(pose(1)).float())
    names = sample["class_names"]
    semantic, instance = sample["semantic"][0].numpy(), sample["instance"][0].numpy()
    assert (semantic[:-1, :4] == names.index("wall")).all()
    assert (semantic[:-1, 4:] == names.index("chair")).all()
    assert (semantic[-1] == -1).all()
    # two chairs with label * 1000 + k ids (frame-local: swapped in frame 100), the wall is stuff
    assert set(np.unique(instance[:-1, 4:6]).tolist()) == {5002}
    assert set(np.unique(instance[:-1, 6:]).tolist()) == {5001}
    assert (instance[:, :4] == 0).all() and (instance[-1] == 0).all()
    colour = scannet_scenes(tmp_path / "25k", ScanNetConfig(frame_step=1, resolution="color"))[0].read([0])
    assert colour["images"].shape == (1, 3, 12, 16) and float(colour["intrinsics"][0, 0, 0]) == 20.0
    with pytest.raises(UserError, match="cannot give ScanNet200"):
        scannet_scenes(tmp_path / "25k", ScanNetConfig(classes="scannet200"))
    with pytest.raises(UserError, match="missing folder"):
        scannet_scenes(tmp_path / "25k", ScanNetConfig(layout="sensreader", label_source="nyu40"))
