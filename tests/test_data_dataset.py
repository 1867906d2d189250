"""SequenceDataset over a folder of scenes and the batch collate."""

from __future__ import annotations

import pytest
import torch

from pano3d.data.dataset import SequenceDataset, collate
from pano3d.data.sample import check_sample
from pano3d.data.sampler import SequenceSamplerConfig
from pano3d.data.synth.writer import generate_dataset
from pano3d.data.transforms import TransformConfig
from pano3d.errors import UserError


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("scenes")
    generate_dataset(out, scenes=2, frames=8, size=(32, 24), seed=9, mesh=False, progress=False)
    return out


def make(root, **kwargs) -> SequenceDataset:
    sampler = SequenceSamplerConfig(num_frames=3, min_stride=1, max_stride=3, seed=4)
    return SequenceDataset.from_folder(root, sampler=sampler, **kwargs)


def test_items_are_valid_sequences(root):
    dataset = make(root, sequences_per_scene=3)
    assert len(dataset) == 6
    for index in range(len(dataset)):
        sample = dataset[index]
        check_sample(sample)
        assert sample["scene"] == f"scene_{index % 2:04d}"
        assert len(sample["frame_ids"]) == 3 and sample["frame_ids"] == dataset.frame_ids(index)
    with pytest.raises(IndexError):
        dataset[6]


def test_deterministic_per_epoch_and_resumable(root):
    a, b = make(root, sequences_per_scene=4), make(root, sequences_per_scene=4)
    b.set_epoch(3)
    b.set_epoch(0)  # "resuming" at epoch 0 gives the same draws as a fresh dataset
    assert [a.frame_ids(i) for i in range(8)] == [b.frame_ids(i) for i in range(8)]
    draws = set()
    for epoch in range(6):
        a.set_epoch(epoch)
        draws.add(tuple(tuple(a.frame_ids(i)) for i in range(8)))
    assert len(draws) > 1


def test_transform_and_collate_through_a_dataloader(root):
    dataset = make(root, transform=TransformConfig(size=(16, 16), crop="random"))
    loader = torch.utils.data.DataLoader(dataset, batch_size=2, collate_fn=collate, num_workers=0)
    (batch,) = list(loader)
    assert batch["images"].shape == (2, 3, 3, 16, 16)
    assert batch["depth"].shape == (2, 3, 16, 16) and batch["intrinsics"].shape == (2, 3, 3, 3)
    assert batch["semantic"].dtype == torch.int64 and batch["camera_poses"].shape == (2, 3, 4, 4)
    assert batch["scene"] == ["scene_0000", "scene_0001"]
    assert len(batch["frame_ids"]) == 2 and len(batch["class_names"][0]) == len(batch["thing_classes"][1])


def test_collate_rejects_unequal_sizes(root):
    dataset = make(root)
    a = dataset[0]
    b = dict(dataset[1])
    b["images"] = b["images"][:, :, :10]
    with pytest.raises(ValueError, match="'images' has different shapes"):
        collate([a, b])


def test_scene_too_short_names_the_scene(root):
    dataset = SequenceDataset.from_folder(root, sampler=SequenceSamplerConfig(num_frames=15))
    with pytest.raises(UserError, match="scene_0000: 8 frames"):
        dataset[0]


def test_empty_folder_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no scene folders"):
        SequenceDataset.from_folder(tmp_path)
