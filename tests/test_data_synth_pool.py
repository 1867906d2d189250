"""The rolling procedural pool: growth with the item index, determinism, on-demand generation."""

from __future__ import annotations

import torch

from pano3d.data.sampler import SequenceSamplerConfig
from pano3d.data.synth.pool import PoolDataset, SynthPoolConfig
from pano3d.data.synth.writer import generate_dataset


def _pool(tmp_path, **kw) -> SynthPoolConfig:
    base = dict(root=str(tmp_path / "pool"), seed=11, frames=3, size=(32, 24), initial_scenes=2,
                scenes_per_item=0.5, window=3)  # fmt: skip
    return SynthPoolConfig(**{**base, **kw})


def test_available_scenes_grow_with_the_item_and_stop_at_max():
    cfg = SynthPoolConfig(initial_scenes=4, scenes_per_item=0.25, max_scenes=10)
    assert [cfg.available(k) for k in (0, 3, 4, 8, 100)] == [4, 4, 5, 6, 10]


def test_items_draw_from_the_newest_window(tmp_path):
    dataset = PoolDataset(_pool(tmp_path), SequenceSamplerConfig(num_frames=2, max_stride=1))
    for item in range(40):
        available = dataset.pool.config.available(item)
        assert max(0, available - 3) <= dataset.scene_index(item) < available


def test_items_are_deterministic_and_scenes_are_generated_on_demand(tmp_path):
    sampler = SequenceSamplerConfig(num_frames=2, max_stride=1)
    first = PoolDataset(_pool(tmp_path / "a"), sampler)[5]
    second = PoolDataset(_pool(tmp_path / "b"), sampler)[5]
    assert first["scene"] == second["scene"]
    assert torch.equal(first["images"], second["images"]) and torch.equal(first["depth"], second["depth"])
    assert (tmp_path / "a" / "pool" / first["scene"] / "meta.json").is_file()


def test_pool_scenes_equal_pano3d_synth_scenes(tmp_path):
    cfg = _pool(tmp_path, image_format="png")
    generate_dataset(
        tmp_path / "synth", scenes=1, frames=3, size=(32, 24), seed=11, mesh=False, progress=False
    )
    dataset = PoolDataset(cfg, SequenceSamplerConfig(num_frames=3, max_stride=1))
    pooled = dataset.pool.scene(0).read([0, 1, 2])
    from pano3d.data.reader import SceneFolder

    synth = SceneFolder(tmp_path / "synth" / "scene_0000").read([0, 1, 2])
    assert torch.equal(pooled["images"], synth["images"])
    assert torch.equal(pooled["semantic"], synth["semantic"])


def test_order_seed_redraws_which_scene_each_item_reads_and_zero_keeps_the_original(tmp_path):
    import numpy as np

    base = SynthPoolConfig(root=str(tmp_path / "pool"), initial_scenes=50, scenes_per_item=0.0, window=50)
    original = PoolDataset(base)
    # order_seed 0 is the draw every earlier run made (exact resume of old run folders)
    expected = [int(np.random.default_rng([base.seed, 0, k, 3]).integers(0, 50)) for k in range(40)]
    assert [original.scene_index(k) for k in range(40)] == expected
    replicate = PoolDataset(SynthPoolConfig(**{**base.__dict__, "order_seed": 1}))
    redrawn = [replicate.scene_index(k) for k in range(40)]
    assert redrawn != expected and all(0 <= i < 50 for i in redrawn)
    assert redrawn == [replicate.scene_index(k) for k in range(40)]  # still a function of the item
