"""`pano3d.geometry.match_cameras`: similarities, RANSAC, the spanning tree and pose averaging on
exact synthetic correspondences (descriptors that match by construction)."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pano3d.geometry.match_cameras import (
    EXHAUSTIVE_BELOW,
    PARTNERS,
    average_over_pairs,
    match_agreement,
    ransac_similarity,
    select_pairs,
    solve_cameras,
    umeyama,
)


def similarity(rng: np.random.Generator, scale: float | None = None) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = (rng.uniform(0.5, 2.0) if scale is None else scale) * Rotation.random(
        random_state=rng
    ).as_matrix()
    out[:3, 3] = rng.normal(size=3)
    return out


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_umeyama_recovers_a_similarity_exactly(seed):
    rng = np.random.default_rng(seed)
    T = similarity(rng)
    a = rng.normal(size=(12, 3))
    np.testing.assert_allclose(umeyama(a, apply(T, a)), T, atol=1e-9)


def test_ransac_similarity_ignores_outliers():
    rng = np.random.default_rng(0)
    T = similarity(rng)
    a = rng.normal(size=(200, 3)) + [0, 0, 4]
    b = apply(T, a)
    wrong = rng.choice(200, 70, replace=False)
    b[wrong] = rng.normal(size=(70, 3)) * 3
    model, inliers = ransac_similarity(a, b, 0.01, rng)
    assert set(np.flatnonzero(~inliers)) == set(wrong)
    np.testing.assert_allclose(model, T, atol=1e-9)


def views(num: int, shared: int = 150, seed: int = 0):
    """`num` views of one cloud (each sees a sliding window of it, in its own frame at its own
    scale), one-hot descriptors per cloud point (matched exactly), c2w similarities."""
    rng = np.random.default_rng(seed)
    cloud = rng.normal(size=(shared + 20 * num, 3)) + [0, 0, 5]
    c2w = [np.eye(4)] + [similarity(rng) for _ in range(num - 1)]
    points, descriptors = [], []
    for i in range(num):
        seen = np.arange(20 * i, 20 * i + shared)
        points.append(apply(np.linalg.inv(c2w[i]), cloud[seen]))
        descriptors.append(torch.nn.functional.one_hot(torch.from_numpy(seen), len(cloud)).float())
    return torch.stack(descriptors), np.stack(points), np.stack(c2w)


def test_solve_cameras_recovers_every_view_through_the_tree():
    descriptors, points, c2w = views(7)
    solved = solve_cameras(descriptors, points, c2w[0], min_inliers=10, threshold=1e-3)
    assert solved.registered.all()
    np.testing.assert_allclose(solved.similarity, c2w, atol=1e-6)
    # view 0 and view 6 share 30 of 150 points; the tree ties every view
    assert len(solved.edges) == 6


def test_a_view_that_shares_nothing_keeps_the_first_pose_and_is_unregistered():
    descriptors, points, c2w = views(3)
    lonely = torch.zeros_like(descriptors[0])
    lonely[:, -1] = 1.0  # every cell matches one point nobody else sees
    descriptors = torch.cat([descriptors, lonely[None]])
    points = np.concatenate([points, points[:1]])
    solved = solve_cameras(descriptors, points, c2w[0], min_inliers=10, threshold=1e-3)
    assert solved.registered.tolist() == [True, True, True, False]
    np.testing.assert_allclose(solved.similarity[3], c2w[0])


def test_pose_averaging_pulls_a_drifted_view_back_to_what_its_pairs_say():
    # the tree left view 2 off by 10 degrees; its pairs with views 0, 1 and 3 (exact here) agree on
    # its true pose: the averaging sweeps bring it back, the first view stays fixed
    rng = np.random.default_rng(2)
    c2w = np.stack([np.eye(4)] + [similarity(rng) for _ in range(3)])
    transforms = {(j, i): np.linalg.inv(c2w[i]) @ c2w[j] for i in range(4) for j in range(4) if i != j}
    inliers = np.full((4, 4), 50)
    start = c2w.copy()
    start[2, :3, :3] = start[2, :3, :3] @ Rotation.from_rotvec([0, 0, np.deg2rad(10)]).as_matrix()
    out = average_over_pairs(start, np.ones(4, bool), transforms, inliers, sweeps=40)
    np.testing.assert_allclose(out, c2w, atol=1e-6)


def test_pairs_are_exhaustive_for_short_sequences_and_bounded_for_long_ones():
    short = torch.nn.functional.normalize(torch.randn(EXHAUSTIVE_BELOW, 5, 8), dim=-1)
    assert len(select_pairs(short)) == EXHAUSTIVE_BELOW * (EXHAUSTIVE_BELOW - 1) // 2
    long = torch.nn.functional.normalize(torch.randn(60, 5, 8), dim=-1)
    pairs = select_pairs(long)
    assert all((i, i + 1) in pairs for i in range(59))
    assert len(pairs) <= 59 + 60 * PARTNERS and all(i < j for i, j in pairs)


def test_match_agreement_prefers_the_true_cameras():
    # 3 views of points in front of them, on a 6 x 8 cell grid of 48 x 64 pixels
    rng = np.random.default_rng(4)
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    grid, size = (6, 8), (48, 64)
    c2w = np.stack([np.eye(4)] * 3)
    for i, angle in enumerate((0.0, 12.0, 24.0)):
        c2w[i, :3, :3] = Rotation.from_euler("y", angle, degrees=True).as_matrix()
        c2w[i, :3, 3] = [0.1 * i, 0, 0]
    cells = np.arange(48)
    u = np.floor((cells % 8 + 0.5) * 8.0)
    v = np.floor((cells // 8 + 0.5) * 8.0)
    depth = rng.uniform(3, 5, 48)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(48)], -1)
    points0 = rays * depth[:, None]
    world = points0
    points, matches = [points0], {}
    for i in (1, 2):  # each view's cells: the first view's points seen from it, matched to their cell
        cam = (world - c2w[i, :3, 3]) @ c2w[i, :3, :3]
        pu, pv = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2], K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
        col, row = np.floor(pu / 8.0), np.floor(pv / 8.0)
        inside = (col >= 0) & (col < 8) & (row >= 0) & (row < 6)
        matches[(0, i)] = (cells[inside], (row * 8 + col)[inside].astype(int))
        points.append(np.full((48, 3), np.nan))
    Ks = np.stack([K] * 3)
    truth = match_agreement(np.stack(points), Ks, c2w, matches, grid, size)
    identity = match_agreement(np.stack(points), Ks, np.stack([np.eye(4)] * 3), matches, grid, size)
    assert truth == 1.0 and identity < 0.6, identity
