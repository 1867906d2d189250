"""Frame streams: independent parts of a CPU inference pass run side by side, one thread each.

Torch parallelises each op over its threads (intra-op), which costs a fork-join per op and runs
small element-wise ops and short GEMMs at a fraction of the cores' speed. Where a model's work
splits into independent parts (the frames of a ViT encoder, the views of a render pass), each
part can instead run as a whole on its own thread, with torch at one thread there. Whether that
is faster depends on the machine and the model (docs/performance.md §9h: on the AVX2-only EPYC
1.03-1.41x faster for the MUSt3R-size sequence when the VM was slow, within +-5 % when it was
fast, slower on the small demo model), so a run uses streams only where the precision probe
measured them faster (`pano3d.runtime.precision`) or where code asks for them (`frame_streams`).

Model code asks `stream_count(items, device)` how many streams to use for `items` independent
parts (1 = run as usual) and runs them with `run_streams(fn, chunks)`. Streams are on inside
`frame_streams(count)` only, for CPU work without autograd; a stream never starts streams itself.
Outputs equal the single-thread computation of each part (a split GEMM may round differently from
the whole one by float32 ulps; tests hold it to 1e-5 of the unsplit model).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, wait
from typing import Any, TypeVar

import torch

from pano3d.layers import blas_linear

T = TypeVar("T")
R = TypeVar("R")

_count = 1
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_inside = threading.local()


@contextlib.contextmanager
def frame_streams(count: int) -> Iterator[None]:
    """Inside the block, model code may split independent work over `count` streams (1: off)."""
    global _count
    if count < 1:
        raise ValueError(f"stream count must be >= 1, got {count}")
    saved, _count = _count, count
    try:
        yield
    finally:
        _count = saved


def configured_streams() -> int:
    return _count


def stream_count(items: int, device: torch.device | str) -> int:
    """How many streams to split `items` independent parts over here (1: do not split)."""
    if _count < 2 or items < 2 or getattr(_inside, "active", False):
        return 1
    if torch.device(device).type != "cpu" or torch.is_grad_enabled():
        return 1
    return min(_count, items)


def split_evenly(items: int, parts: int) -> list[slice]:
    """`parts` contiguous slices covering range(items), sizes differing by at most one."""
    bounds = [items * i // parts for i in range(parts + 1)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def _executor(workers: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    if _pool is None or _pool_size < workers:
        if _pool is not None:
            _pool.shutdown(wait=True)
        _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pano3d-stream")
        _pool_size = workers
    return _pool


def run_streams(fn: Callable[[T], R], chunks: Sequence[T]) -> list[R]:
    """[fn(chunk) for chunk in chunks], each chunk on its own thread (the first on the caller's),
    torch at one intra-op thread meanwhile; grad / inference mode and CPU autocast carry over."""
    if len(chunks) < 2:
        return [fn(c) for c in chunks]
    inference = torch.is_inference_mode_enabled()
    grad = torch.is_grad_enabled()
    autocast = torch.is_autocast_enabled("cpu")
    autocast_dtype = torch.get_autocast_dtype("cpu")

    def call(chunk: T) -> R:
        _inside.active = True
        torch.set_num_threads(1)  # this thread's own OpenMP setting, too
        try:
            with contextlib.ExitStack() as stack:
                stack.enter_context(torch.inference_mode() if inference else torch.set_grad_enabled(grad))
                if autocast:
                    stack.enter_context(torch.autocast("cpu", dtype=autocast_dtype))
                return fn(chunk)
        finally:
            _inside.active = False

    threads = torch.get_num_threads()
    with blas_linear.single_worker():
        futures = [_executor(len(chunks) - 1).submit(call, c) for c in chunks[1:]]
        try:
            first = call(chunks[0])
        finally:
            wait(futures)  # no stream may outlive the call, even when the first one failed
            torch.set_num_threads(threads)
        return [first, *(f.result() for f in futures)]


def in_frame_streams(fn: Callable[[torch.Tensor], Any], frames: torch.Tensor) -> Any:
    """fn(frames) for a per-frame fn of (F, ...) -> (F, ...) or a tuple of such tensors: split over
    streams where they are on, the parts concatenated along the frames."""
    streams = stream_count(frames.shape[0], frames.device)
    if streams < 2:
        return fn(frames)
    parts = run_streams(fn, [frames[s] for s in split_evenly(frames.shape[0], streams)])
    if isinstance(parts[0], tuple):
        return tuple(torch.cat(column) for column in zip(*parts))
    return torch.cat(parts)
