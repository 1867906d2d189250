import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pano3d.geometry.alignment import Sim3, umeyama_alignment


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 20.0))
def test_recovers_a_random_similarity(seed, scale):
    rng = np.random.default_rng(seed)
    source = rng.normal(size=(40, 3))
    rotation = Rotation.random(random_state=seed).as_matrix()
    translation = rng.normal(size=3) * 5
    target = scale * source @ rotation.T + translation
    sim3 = umeyama_alignment(source, target)
    assert not sim3.degenerate
    assert sim3.scale == pytest.approx(scale, rel=1e-8)
    np.testing.assert_allclose(sim3.rotation, rotation, atol=1e-8)
    np.testing.assert_allclose(sim3.apply(source), target, atol=1e-7 * max(1.0, scale))
    np.testing.assert_allclose(sim3.matrix()[:3, :3], scale * rotation, atol=1e-7 * max(1.0, scale))


def test_reflection_is_not_returned():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(30, 3))
    mirrored = source * np.array([1.0, 1.0, -1.0])
    sim3 = umeyama_alignment(source, mirrored)
    assert np.linalg.det(sim3.rotation) == pytest.approx(1.0)


def test_rigid_mode_keeps_scale_one_and_weights_select_points():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(20, 3))
    target = 3.0 * source + 1.0
    assert umeyama_alignment(source, target, with_scale=False).scale == 1.0
    outliers = target.copy()
    outliers[:5] += 100.0
    weights = np.r_[np.zeros(5), np.ones(15)]
    sim3 = umeyama_alignment(source, outliers, weights=weights)
    assert sim3.scale == pytest.approx(3.0)
    np.testing.assert_allclose(sim3.translation, [1.0, 1.0, 1.0], atol=1e-9)


@pytest.mark.parametrize(
    "source, target",
    [
        (np.ones((10, 3)), np.random.default_rng(0).normal(size=(10, 3))),  # all points identical
        (np.zeros((2, 3)), np.ones((2, 3))),  # fewer than 3 points
        (np.full((5, 3), np.nan), np.ones((5, 3))),  # NaN everywhere
        (np.zeros((0, 3)), np.zeros((0, 3))),
    ],
)
def test_degenerate_input_gives_identity(source, target):
    sim3 = umeyama_alignment(source, target)
    assert sim3.degenerate and sim3.scale == 1.0
    np.testing.assert_array_equal(sim3.rotation, np.eye(3))
    np.testing.assert_array_equal(sim3.translation, np.zeros(3))


def test_nan_pairs_are_dropped():
    rng = np.random.default_rng(3)
    source = rng.normal(size=(10, 3))
    target = 2.0 * source
    source[0, 1] = np.nan
    sim3 = umeyama_alignment(source, target)
    assert not sim3.degenerate and sim3.scale == pytest.approx(2.0)
    assert isinstance(Sim3().apply(np.zeros((2, 3))), np.ndarray)
