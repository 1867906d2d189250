"""Sequence sampler: the paper's start / stride rule, determinism per (epoch, index)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.data.sampler import SequenceSamplerConfig, sample_sequence
from pano3d.errors import UserError


@settings(max_examples=200, deadline=None)
@given(
    available=st.integers(1, 400),
    num_frames=st.integers(1, 20),
    subsample=st.integers(1, 25),
    min_stride=st.integers(1, 4),
    extra_stride=st.integers(0, 4),
    epoch=st.integers(0, 1000),
    index=st.integers(0, 10**6),
)
def test_sequence_properties(available, num_frames, subsample, min_stride, extra_stride, epoch, index):
    frame_ids = [10 * i + 3 for i in range(available)]  # arbitrary, increasing ids
    cfg = SequenceSamplerConfig(num_frames, subsample, min_stride, min_stride + extra_stride, seed=1)
    pool = frame_ids[::subsample]
    if len(pool) < num_frames:
        with pytest.raises(UserError, match="sequences need"):
            sample_sequence(frame_ids, cfg, epoch, index)
        return
    ids = sample_sequence(frame_ids, cfg, epoch, index)
    assert len(ids) == num_frames
    assert all(i in pool for i in ids)
    positions = [pool.index(i) for i in ids]
    strides = {b - a for a, b in zip(positions, positions[1:])}
    assert len(strides) <= 1  # one constant stride
    if strides:
        (stride,) = strides
        largest_fitting = (len(pool) - 1) // (num_frames - 1)
        assert 1 <= stride <= cfg.max_stride
        assert stride >= min(cfg.min_stride, largest_fitting)
    assert ids == sample_sequence(frame_ids, cfg, epoch, index)  # deterministic, resumable


def test_random_start_and_stride_cover_the_range():
    cfg = SequenceSamplerConfig(num_frames=15, subsample=1, min_stride=1, max_stride=4)
    frame_ids = list(range(200))
    draws = [sample_sequence(frame_ids, cfg, epoch=0, index=i) for i in range(300)]
    strides = {d[1] - d[0] for d in draws}
    starts = {d[0] for d in draws}
    assert strides == {1, 2, 3, 4}
    assert len(starts) > 50 and min(starts) < 20 and max(starts) > 120


def test_epochs_and_seeds_change_the_draw():
    frame_ids = list(range(100))
    cfg = SequenceSamplerConfig(num_frames=5)
    by_epoch = {tuple(sample_sequence(frame_ids, cfg, epoch, 0)) for epoch in range(20)}
    by_seed = {tuple(sample_sequence(frame_ids, SequenceSamplerConfig(5, seed=s), 0, 0)) for s in range(20)}
    assert len(by_epoch) > 10 and len(by_seed) > 10


def test_subsample_every_kth():
    cfg = SequenceSamplerConfig(num_frames=4, subsample=20, min_stride=1, max_stride=1)
    ids = sample_sequence(list(range(0, 200)), cfg, 0, 0)
    assert all(i % 20 == 0 for i in ids) and [b - a for a, b in zip(ids, ids[1:])] == [20, 20, 20]


def test_bad_config():
    with pytest.raises(UserError, match="min_stride"):
        sample_sequence(list(range(50)), SequenceSamplerConfig(min_stride=3, max_stride=2), 0, 0)


def test_stride_curriculum_widens_from_min_to_max_stride():
    cfg = SequenceSamplerConfig(num_frames=4, min_stride=1, max_stride=5, stride_ramp_items=1000)
    frame_ids = list(range(100))

    def strides(indices):
        draws = [sample_sequence(frame_ids, cfg, 0, i) for i in indices]
        return {d[1] - d[0] for d in draws}

    assert strides(range(0, 200)) == {1}  # max stride 1 + int(4 * i / 1000) = 1 below item 250
    assert strides(range(500, 700)) <= {1, 2, 3}
    assert strides(range(1000, 1300)) == {1, 2, 3, 4, 5}
    assert [cfg.max_stride_at(i) for i in (0, 250, 500, 999, 1000, 10**6)] == [1, 2, 3, 4, 5, 5]
    # off (the default): every item draws from the whole range, with the draws of before
    plain = SequenceSamplerConfig(num_frames=4, min_stride=1, max_stride=5)
    assert {plain.max_stride_at(i) for i in (0, 10**6)} == {5}
    with pytest.raises(UserError, match="stride_ramp_items"):
        sample_sequence(frame_ids, SequenceSamplerConfig(stride_ramp_items=-1), 0, 0)
