"""`pano3d.refine.align.fit_to_model`: the Sim(3) from refined points onto the model's, robust to a
low-parallax point near infinity (which shrank Umeyama's scale to ~1e-4 on a held-out scene)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pano3d.refine.align import fit_to_model
from pano3d.refine.sparse import SparseScene
from pano3d.refine.tracks import Tracks


def _scene_and_model(seed: int, far: float | None):
    """One frame's view of 400 points in the refined frame, a known Sim(3) of them stored as the
    model's points at the observed pixels; `far`: one track put that far away (refined frame)."""
    rng = np.random.default_rng(seed)
    num, height, width = 400, 20, 20
    xyz = rng.normal(size=(num, 3)) * 0.3
    if far is not None:
        xyz[0] = [far, far / 3, far / 2]
    scale, rotation = rng.uniform(2.0, 10.0), Rotation.random(random_state=seed).as_matrix()
    shift = rng.normal(size=3)
    truth = scale * xyz @ rotation.T + shift
    if far is not None:  # the model's point at that pixel is an ordinary one
        truth[0] = truth[1] + 0.1
    xy = np.stack([np.arange(num) % width, np.arange(num) // width], axis=1).astype(np.float64)
    points = truth.reshape(height, width, 3)[None]
    valid = np.ones((1, height, width), bool)
    tracks = Tracks(np.arange(num), np.zeros(num, np.int64), np.arange(num), xy)
    scene = SparseScene(np.eye(3)[None], np.eye(4)[None], tracks, xyz, np.ones(1, bool))
    return scene, points, valid, scale, rotation


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("far", [None, 5e4])
def test_sim3_recovers_the_scale_with_a_point_near_infinity(seed, far):
    scene, points, valid, scale, rotation = _scene_and_model(seed, far)
    sim = fit_to_model(scene, points, valid)
    assert not sim.degenerate
    assert sim.scale == pytest.approx(scale, rel=1e-3)
    np.testing.assert_allclose(sim.rotation, rotation, atol=1e-3)
