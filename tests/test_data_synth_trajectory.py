"""Camera paths without jumps (generator version pano3d-synth-2) and the old version kept."""

from __future__ import annotations

import numpy as np
import pytest

from pano3d.data.synth.generate import GENERATOR_VERSION, MAX_TURN_DEG, generate_scene, scene_seed
from pano3d.data.synth.pool import SynthPool, SynthPoolConfig
from pano3d.data.synth.scene import build_scene
from pano3d.data.synth.trajectory import camera_path, limit_turns
from pano3d.errors import UserError
from pano3d.eval.cameras import rotation_angle_deg


def turns(c2w: np.ndarray) -> np.ndarray:
    """Rotation angle [degrees] between consecutive frames (F - 1,)."""
    return rotation_angle_deg(np.swapaxes(c2w[:-1, :3, :3], 1, 2) @ c2w[1:, :3, :3])


def test_consecutive_frames_turn_at_most_the_bound_over_many_seeds():
    bound = MAX_TURN_DEG[GENERATOR_VERSION]
    assert bound is not None
    worst_old, worst_new = [], []
    for i in range(24):
        seed = scene_seed(555, i)
        scene = build_scene(np.random.default_rng(seed))
        old, _ = camera_path(np.random.default_rng(seed + 1), scene, 24, 64, 48)
        new, _ = camera_path(np.random.default_rng(seed + 1), scene, 24, 64, 48, max_turn_deg=bound)
        worst_old.append(turns(old).max())
        worst_new.append(turns(new).max())
        np.testing.assert_array_equal(new[:, :3, 3], old[:, :3, 3])  # the same walk, only turns limited
    assert max(worst_new) <= bound + 1e-6
    assert max(worst_old) > 60  # version 1 jumps: the bound is not vacuous on these seeds


def test_limit_turns_follows_the_target_orientations():
    c2w = np.tile(np.eye(4), (6, 1, 1))
    angle = np.radians(40.0)
    c2w[3:, :3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    limited = limit_turns(c2w, 15.0)
    np.testing.assert_allclose(turns(limited), [0, 0, 15, 15, 10], atol=1e-9)  # catches up, then stays
    np.testing.assert_allclose(limited[-1], c2w[-1], atol=1e-12)


def test_versions_are_recorded_and_the_old_one_is_reproducible(tmp_path):
    new = generate_scene(7, frames=8, size=(32, 24))
    old = generate_scene(7, frames=8, size=(32, 24), version="pano3d-synth-1")
    assert new.generator_version == GENERATOR_VERSION == "pano3d-synth-2"
    assert old.generator_version == "pano3d-synth-1"
    # version 1 is exactly the unbounded path of the same random stream
    rng = np.random.default_rng(7)
    geometry = build_scene(rng)
    from pano3d.data.synth.render import Renderer

    renderer = Renderer(geometry, shadows=True, exposure=float(rng.uniform(0.9, 1.2)))
    c2w, k = camera_path(rng, geometry, 8, 32, 24, first_hit=renderer.caster.first_hit)
    np.testing.assert_array_equal(old.camera_poses, c2w)
    np.testing.assert_array_equal(old.intrinsics, k)
    np.testing.assert_array_equal(new.intrinsics, old.intrinsics)
    np.testing.assert_array_equal(new.camera_poses[:, :3, 3], old.camera_poses[:, :3, 3])
    with pytest.raises(UserError, match="unknown generator version"):
        generate_scene(7, frames=2, size=(16, 16), version="pano3d-synth-9")


def test_pool_uses_the_new_version_and_refuses_to_mix(tmp_path):
    config = SynthPoolConfig(root=str(tmp_path / "pool"), frames=3, size=(24, 16), initial_scenes=1)
    scene = SynthPool(config).scene(0)
    assert scene.meta["generator_version"] == GENERATOR_VERSION
    old = SynthPoolConfig(root=config.root, frames=3, size=(24, 16), generator_version="pano3d-synth-1")
    with pytest.raises(UserError, match="generator_version: pano3d-synth-2"):
        SynthPool(old).scene(0)
    with pytest.raises(UserError, match="unknown generator_version"):
        SynthPool(SynthPoolConfig(root=config.root, generator_version="x"))
