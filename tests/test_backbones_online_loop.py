"""The shared online loop (backbones/online/loop.py): update passes, then lazy render chunks."""

from __future__ import annotations

import pytest

from pano3d.backbones.online.loop import batched, frame_chunks, run_online_loop


def test_updates_run_now_in_order_with_refinements_and_renders_run_lazily():
    calls: list[tuple] = []

    def update(batch, state):
        calls.append(("update", tuple(batch), state))
        return (state or 0) + len(batch)

    def render(chunk, state):
        calls.append(("render", tuple(chunk), state))
        return sum(chunk) * state

    state, rendered = run_online_loop([[0, 1], [2]], [[5], [6, 7]], update, render, num_refinements=1)
    assert state == 6
    updates = [("update", (0, 1), None), ("update", (2,), 2), ("update", (0, 1), 3), ("update", (2,), 5)]
    assert calls == updates
    assert list(rendered) == [30, 78]
    assert calls[4:] == [("render", (5,), 6), ("render", (6, 7), 6)]


def test_the_loop_needs_an_update_batch_and_non_negative_refinements():
    with pytest.raises(ValueError, match="at least one update batch"):
        run_online_loop([], [[0]], lambda b, s: s, lambda c, s: c)
    with pytest.raises(ValueError, match="num_refinements"):
        run_online_loop([[0]], [], lambda b, s: 1, lambda c, s: c, num_refinements=-1)


def test_frame_chunks_cover_every_frame_once():
    assert frame_chunks(7, 3) == [range(0, 3), range(3, 6), range(6, 7)]
    assert frame_chunks(0, 3) == []
    with pytest.raises(ValueError, match=">= 1"):
        frame_chunks(4, 0)


def test_batched_reads_the_stream_only_as_far_as_needed():
    read: list[int] = []

    def stream():
        for i in range(5):
            read.append(i)
            yield i

    chunks = batched(stream(), 2)
    assert next(chunks) == [0, 1] and read == [0, 1]
    assert list(chunks) == [[2, 3], [4]]
    with pytest.raises(ValueError, match=">= 1"):
        next(batched([1], 0))
