"""A rolling, deterministic pool of procedural scenes for training without a fixed dataset.

Scene i of a pool is always `generate_scene(scene_seed(seed, i), frames, size, version=generator_version)`
(default: the current generator, whose trajectories turn by a bounded angle per frame), written to
`root/scene_{i:04d}/` (the layout of `pano3d synth`, so `pano3d synth ROOT --seed S --frames F
--size WxH --no-mesh` pre-fills the same scenes). The pool grows with the training position:

    scenes available to item k:   n(k) = min(max_scenes, initial_scenes + floor(k * scenes_per_item))
    scene of item k:              uniform over the newest `window` of them, drawn from (seed, epoch, k)

so the data of every step is a function of the step alone (resume stays exact), training sees a
new scene every 1 / scenes_per_item items, and a missing scene is generated where it is first
needed (in the DataLoader worker: the second core renders while the first trains). Scenes are
cheap to regenerate, so the pool folder can be deleted at any time. A scene folder written by
another generator version than the config's is an error (a pool never mixes versions): continue an
older pool with `generator_version: pano3d-synth-1`, or give the new version a new root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch.utils.data

from pano3d.data.reader import SceneFolder
from pano3d.data.sampler import SequenceSamplerConfig, sample_sequence, sampler_rng
from pano3d.data.synth.generate import GENERATOR_VERSION, MAX_TURN_DEG, generate_scene, scene_seed
from pano3d.data.synth.writer import scene_name, write_scene
from pano3d.data.transforms import TransformConfig, apply_transforms
from pano3d.errors import UserError

# virtual items per epoch: the pool never runs out, so one "epoch" covers any realistic run
POOL_EPOCH_ITEMS = 1 << 30


@dataclass
class SynthPoolConfig:
    """root: pool folder; seed: base seed of scene i (`scene_seed(seed, i)`); frames / size
    (width, height): of each rendered scene; initial_scenes: scenes available from item 0;
    scenes_per_item: pool growth per training item; window: items draw from the newest `window`
    scenes; max_scenes: the pool stops growing there; order_seed: another draw of which scene each
    item reads, over the same scenes (0: the original order); generator_version: of every scene
    (`pano3d.data.synth.generate.MAX_TURN_DEG`)."""

    root: str = "data/synth_pool"
    seed: int = 10_000_019
    order_seed: int = 0  # which scene each item reads (not the scenes themselves): a run's replicate
    frames: int = 16
    size: tuple[int, int] = (224, 168)
    initial_scenes: int = 32
    scenes_per_item: float = 1 / 16
    window: int = 2048
    max_scenes: int = 100_000
    image_format: str = "jpg"
    generator_version: str = GENERATOR_VERSION

    def validate(self) -> None:
        if self.frames < 1 or self.initial_scenes < 1 or self.window < 1 or self.max_scenes < 1:
            raise UserError("pool config: frames, initial_scenes, window and max_scenes must be >= 1")
        if self.scenes_per_item < 0:
            raise UserError(f"pool config: scenes_per_item must be >= 0, got {self.scenes_per_item}")
        if self.generator_version not in MAX_TURN_DEG:
            raise UserError(
                f"pool config: unknown generator_version {self.generator_version!r}; "
                f"known: {', '.join(MAX_TURN_DEG)}"
            )
        if self.image_format not in ("png", "jpg"):
            raise UserError(f"pool config: image_format must be png or jpg, got {self.image_format!r}")

    def available(self, item: int) -> int:
        """Number of scenes item `item` may draw from."""
        return min(self.max_scenes, self.initial_scenes + math.floor(item * self.scenes_per_item))


class SynthPool:
    """Scene folders of a pool, generated on first use."""

    def __init__(self, config: SynthPoolConfig) -> None:
        config.validate()
        self.config = config
        self.root = Path(config.root)

    def folder(self, index: int) -> Path:
        return self.root / scene_name(index)

    def scene(self, index: int) -> SceneFolder:
        """The scene folder of pool scene `index`, rendered and written first if missing."""
        folder = self.folder(index)
        cfg = self.config
        if not (folder / "meta.json").is_file():
            data = generate_scene(scene_seed(cfg.seed, index), cfg.frames, tuple(cfg.size), name=folder.name,
                                  version=cfg.generator_version)  # fmt: skip
            try:
                write_scene(data, folder, image_format=cfg.image_format, mesh_max_edge=None,  # type: ignore[arg-type]
                            extra_meta={"dataset_seed": cfg.seed, "index": index})  # fmt: skip
            except OSError:
                if not (folder / "meta.json").is_file():  # another process won the rename: same bytes
                    raise
        scene = SceneFolder(folder)
        found = scene.meta.get("generator_version")
        if found != cfg.generator_version:
            raise UserError(
                f"pool scene {folder} was generated by {found}, the pool config asks for "
                f"{cfg.generator_version}; set pool.generator_version: {found} to continue this pool, "
                "or give the pool a new root"
            )
        return scene


class PoolDataset(torch.utils.data.Dataset):
    """Training sequences from a `SynthPool`; item k reads the scene `n(k)` allows (module doc).

    Use it with an unshuffled sampler (`data.shuffle: false`): the item index is then the global
    position in training, which is what makes the pool grow with the steps.
    """

    def __init__(
        self,
        pool: SynthPoolConfig,
        sampler: SequenceSamplerConfig | None = None,
        transform: TransformConfig | None = None,
    ) -> None:
        self.pool = SynthPool(pool)
        self.sampler = sampler or SequenceSamplerConfig()
        self.transform = transform
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return POOL_EPOCH_ITEMS

    def scene_index(self, item: int) -> int:
        """Pool scene that item `item` of the current epoch reads."""
        item = self.epoch * POOL_EPOCH_ITEMS + item
        available = self.pool.config.available(item)
        low = max(0, available - self.pool.config.window)
        rng = sampler_rng(self.pool.config.seed, self.epoch, item, stream=3, salt=self.pool.config.order_seed)
        return int(rng.integers(low, available))

    def __getitem__(self, item: int) -> dict:
        if not 0 <= item < len(self):
            raise IndexError(item)
        scene = self.pool.scene(self.scene_index(item))
        frames = sample_sequence(scene.frame_ids, self.sampler, self.epoch, item, scene=scene.name)
        sample = scene.read(frames)
        if self.transform is not None:
            sample = apply_transforms(sample, self.transform, self.epoch, item)
        return sample
