from pathlib import Path

import pytest
import torch

from pano3d.config import from_dict
from pano3d.data.real import RealDataConfig, ScanNetConfig, build_real_dataset
from pano3d.data.sample import collate
from pano3d.errors import UserError
from pano3d.train.distributed import ShardedBatchSampler
from support.real_data_fixtures import write_scannet_scene, write_scannetpp_scene


def test_scannet_dataset_from_a_config_dict_with_split_and_batching(tmp_path):
    for index in range(3):
        write_scannet_scene(tmp_path / "scannet", name=f"scene000{index}_00", frames=8, lost=5)
    (tmp_path / "train.txt").write_text("scene0000_00\nscene0002_00\n")
    cfg = from_dict(RealDataConfig, {
        "dataset": "scannet", "root": str(tmp_path / "scannet"), "split_file": str(tmp_path / "train.txt"),
        "num_frames": 3, "max_stride": 2, "sequences_per_scene": 2,
        "scannet": {"label_source": "nyu40", "frame_step": 1},
    })
    dataset = build_real_dataset(cfg)
    assert len(dataset) == 4 and [s.name for s in dataset.scenes] == ["scene0000_00", "scene0002_00"]
    sampler = ShardedBatchSampler(len(dataset), batch_size=2, seed=1)
    batch = collate([dataset[i] for i in next(iter(sampler))])
    assert batch["images"].shape == (2, 3, 3, 6, 8)
    assert all(5 not in ids for ids in batch["frame_ids"])  # lost-tracking frame never sampled
    dataset.set_epoch(1)
    again = [dataset[i]["frame_ids"] for i in range(4)]
    dataset.set_epoch(1)
    assert [dataset[i]["frame_ids"] for i in range(4)] == again


def test_scannet200_and_scannetpp_and_errors(tmp_path):
    write_scannet_scene(tmp_path / "scannet", frames=4, lost=-1)
    cfg = RealDataConfig(dataset="scannet200", root=tmp_path / "scannet", num_frames=2,
                         scannet=ScanNetConfig(frame_step=1))
    dataset = build_real_dataset(cfg)
    assert len(dataset[0]["class_names"]) == 200
    write_scannetpp_scene(tmp_path / "pp", frames=5)
    pp = build_real_dataset(from_dict(RealDataConfig, {"dataset": "scannetpp", "root": str(tmp_path / "pp"),
                                                       "num_frames": 2, "scannetpp": {"frame_step": 1}}))
    assert pp[0]["images"].dtype == torch.float32
    with pytest.raises(UserError, match="split_file"):
        build_real_dataset(RealDataConfig(root=tmp_path / "scannet", split_file=Path(tmp_path / "none.txt")))
    with pytest.raises(UserError, match="allowed values"):
        from_dict(RealDataConfig, {"dataset": "matterport"})
