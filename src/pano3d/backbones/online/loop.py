"""The online loop: keyframes -> memory updates -> render chunks, one piece of code for three users.

    state, rendered = run_online_loop(update_batches, chunks, update, render, num_refinements)

1. Every batch of `update_batches` is one `update(batch, state) -> state` call, in order; the
   batches are replayed `num_refinements` more times against the full memory.
2. Every chunk of `chunks` is one `render(chunk, state)` call against the final state. The chunks
   are rendered lazily, as the returned iterator is read, so a chunk source may itself be a stream.

The three users differ by parameters and by the step they plug in, not by a copy of the loop:

- whole-sequence prediction (`inference.predictor`): linspace keyframes (`keyframes.py`, `round`),
  one update batch (all keyframes), no refinement, chunks `frame_chunks(N, render_chunk)`;
- streaming (`inference.streaming`): the same keyframes (or given ones) and update, chunks
  `batched(frames, chunk)` read from the frame stream as they are rendered;
- the official offline sequence (`offline.py`): linspace keyframes (`floor`), the official
  `memory_batches`, `num_refinements` replays, chunks = size groups of all (or the other) views.

The prediction users plug in the `Pano3D` model's update / render (geometry and segmentation
queries, `inference.online`); the official offline sequence plugs in the bare backbone's decoder
calls (raw pointmaps, official replay of the update batches).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from itertools import islice
from typing import TypeVar

Batch = TypeVar("Batch")
Chunk = TypeVar("Chunk")
State = TypeVar("State")
Result = TypeVar("Result")
Item = TypeVar("Item")


def run_online_loop(
    update_batches: Sequence[Batch],
    chunks: Iterable[Chunk],
    update: Callable[[Batch, State | None], State],
    render: Callable[[Chunk, State], Result],
    num_refinements: int = 0,
) -> tuple[State, Iterator[Result]]:
    """Run the update passes now; return (final state, lazy iterator of `render` results per chunk)."""
    if num_refinements < 0:
        raise ValueError(f"num_refinements must be >= 0, got {num_refinements}")
    state: State | None = None
    for _ in range(num_refinements + 1):
        for batch in update_batches:
            state = update(batch, state)
    if state is None:
        raise ValueError("the online loop needs at least one update batch")
    final: State = state
    return final, (render(chunk, final) for chunk in chunks)


def frame_chunks(num_frames: int, size: int) -> list[range]:
    """Consecutive frame ranges of `size` frames (the last one may be shorter)."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    return [range(start, min(start + size, num_frames)) for start in range(0, num_frames, size)]


def batched(items: Iterable[Item], size: int) -> Iterator[list[Item]]:
    """Consecutive lists of `size` items read lazily from `items` (the last one may be shorter)."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    iterator = iter(items)
    while batch := list(islice(iterator, size)):
        yield batch
