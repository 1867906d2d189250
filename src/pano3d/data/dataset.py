"""`torch.utils.data.Dataset` of training sequences over a set of scenes.

Item `index` reads scene `index % len(scenes)`, draws its frames with the sequence sampler and
applies the transforms, all seeded by (seed, epoch, index): call `set_epoch` at each epoch start;
the same (epoch, index) always gives the same sample, so training can resume exactly.
Any object with `name`, `frame_ids` and `read(frame_ids) -> sample dict` can be a scene, so the
real-data readers plug in unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import torch.utils.data

from pano3d.data.reader import SceneFolder, list_scene_folders
from pano3d.data.sample import collate
from pano3d.data.sampler import SequenceSamplerConfig, sample_sequence
from pano3d.data.transforms import TransformConfig, apply_transforms
from pano3d.errors import UserError

__all__ = ["SceneSource", "SequenceDataset", "collate"]


class SceneSource(Protocol):
    name: str
    frame_ids: list[int]

    def read(self, frame_ids: Sequence[int]) -> dict: ...


class SequenceDataset(torch.utils.data.Dataset):
    """Sequences drawn from `scenes`; `sequences_per_scene` items per scene and epoch."""

    def __init__(
        self,
        scenes: Sequence[SceneSource],
        sampler: SequenceSamplerConfig | None = None,
        transform: TransformConfig | None = None,
        sequences_per_scene: int = 1,
    ):
        if not scenes:
            raise ValueError("SequenceDataset needs at least one scene")
        self.scenes = list(scenes)
        self.sampler = sampler or SequenceSamplerConfig()
        self.transform = transform
        self.sequences_per_scene = int(sequences_per_scene)
        self.epoch = 0

    @classmethod
    def from_folder(cls, root: str | Path, **kwargs) -> SequenceDataset:
        """All scene folders (written by `pano3d synth`) directly under `root`."""
        folders = list_scene_folders(root)
        if not folders:
            raise UserError(
                f"{root} holds no scene folders (sub-folders with a depth/ folder); run 'pano3d synth {root}'"
            )
        return cls([SceneFolder(p) for p in folders], **kwargs)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.scenes) * self.sequences_per_scene

    def frame_ids(self, index: int) -> list[int]:
        """The frames item `index` of the current epoch uses (without reading them)."""
        scene = self.scenes[index % len(self.scenes)]
        return sample_sequence(scene.frame_ids, self.sampler, self.epoch, index, scene=scene.name)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        sample = self.scenes[index % len(self.scenes)].read(self.frame_ids(index))
        if self.transform is not None:
            sample = apply_transforms(sample, self.transform, self.epoch, index)
        return sample
