"""CPU float32 inference linears through numpy's BLAS (OpenBLAS in the numpy wheels) instead of MKL.

Why: torch's float32 `F.linear` on CPU calls MKL's sgemm. On the AVX2-only AMD EPYC this project
met in sessions 4-6, MKL reached 64-76 GFLOP/s on ViT-L shapes with one thread, while the OpenBLAS
that ships inside numpy's wheels (Haswell kernels) reached 77-86 GFLOP/s on the same arrays
(`benchmarks/gemm_backends.py`, benchmarks/results/gemm_backends_*.json). On other CPUs the ranking
differs (on the AVX-512 EPYC oneDNN was the fastest), so a run takes this path only where the
precision probe measured it faster (`pano3d.runtime.precision`).

The numpy path is taken only where it computes the same function as `F.linear` (to float32
rounding): CPU float32 tensors, grad disabled (`no_grad` / `inference_mode`), no autocast, not
traced by `torch.compile`. Everything else runs the plain `F.linear`. No weight copy is made: numpy
reads the (out, in) weight transposed in place. The output is a torch tensor that numpy writes
into; the bias is added in place afterwards.

Threads: numpy's BLAS is held at one thread (threadpoolctl) inside `blas_threads(n)`, and the rows
of each GEMM are split over `n` Python threads instead (numpy releases the GIL in its matmul), `n`
= torch's thread count, so `--threads` means the same on both paths. Why not OpenBLAS's own
threads: after each call they keep spinning (up to ~2^28 cycles) and take the cores from torch's
element-wise ops between the GEMMs; with 2 threads the MUSt3R sequence then took 1.4x longer.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.onednn_linear import OneDNNLinear, clear_prepacked


@functools.cache
def blas_info() -> dict | None:
    """numpy's BLAS as threadpoolctl reports it ({'internal_api': 'openblas', 'prefix': ...,
    'version': ..., 'architecture': 'Haswell', ...}), or None where threadpoolctl or a BLAS is missing."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    numpy_dir = os.path.dirname(np.__file__)  # wheels put the library in numpy/ or numpy.libs/
    pools = [p for p in threadpool_info() if p.get("user_api") == "blas"]
    pools.sort(key=lambda p: not str(p.get("filepath", "")).startswith(numpy_dir))
    return pools[0] if pools else None


def blas_label() -> str:
    info = blas_info()
    if info is None:
        return "numpy BLAS"
    parts = [info.get("internal_api", "blas"), info.get("version"), info.get("architecture")]
    return "numpy " + " ".join(str(p) for p in parts if p)


@functools.cache
def blas_linear_supported() -> bool:
    """Whether the numpy path runs here and matches `F.linear` in float32."""
    try:
        generator = torch.Generator().manual_seed(0)
        x = torch.randn(5, 3, 24, generator=generator)
        w = torch.randn(16, 24, generator=generator)
        b = torch.randn(16, generator=generator)
        with torch.no_grad():
            want = F.linear(x, w, b)
            got = _blas_linear(x, w, b)
        return got.shape == want.shape and bool(torch.allclose(got, want, rtol=1e-5, atol=1e-5))
    except Exception:  # a numpy without BLAS matmul or a torch without numpy interop
        return False


MIN_ROWS_PER_WORKER = 128  # below this a GEMM stays on one thread (splitting costs more than it gains)
_workers = 1  # row blocks per GEMM; set by `blas_threads`
_pool: ThreadPoolExecutor | None = None


def _row_blocks(rows: int, workers: int) -> list[tuple[int, int]]:
    count = max(1, min(workers, rows // MIN_ROWS_PER_WORKER))
    bounds = [rows * i // count for i in range(count + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def _blas_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """x (..., in) @ weight.T + bias, float32 CPU, computed by numpy's matmul (rows split over the
    `blas_threads` workers)."""
    rows = x.reshape(-1, x.shape[-1])
    if not rows.is_contiguous():
        rows = rows.contiguous()
    out = torch.empty(rows.shape[0], weight.shape[0], dtype=torch.float32)
    a, w_t, c = rows.numpy(), weight.numpy().T, out.numpy()
    blocks = _row_blocks(a.shape[0], _workers)
    if len(blocks) == 1 or _pool is None:
        np.matmul(a, w_t, out=c)
    else:
        futures = [_pool.submit(np.matmul, a[lo:hi], w_t, out=c[lo:hi]) for lo, hi in blocks[1:]]
        lo, hi = blocks[0]
        np.matmul(a[lo:hi], w_t, out=c[lo:hi])
        for future in futures:
            future.result()
    if bias is not None:
        out.add_(bias)
    return out.reshape(*x.shape[:-1], weight.shape[0])


def _applies(x: torch.Tensor, weight: torch.Tensor) -> bool:
    return (
        x.dtype == torch.float32
        and weight.dtype == torch.float32
        and x.device.type == "cpu"
        and weight.device.type == "cpu"
        and x.dim() >= 2
        and x.numel() > 0
        and weight.is_contiguous()
        and not torch.is_grad_enabled()
        and not torch.is_autocast_enabled("cpu")
        and not torch.compiler.is_compiling()
    )


class BlasLinear(nn.Linear):
    """`nn.Linear` (same parameters and state_dict keys) with the numpy-BLAS CPU inference path."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_features) -> (..., out_features)."""
        if _applies(x, self.weight) and (self.bias is None or self.bias.dtype == torch.float32):
            return _blas_linear(x, self.weight, self.bias)
        return F.linear(x, self.weight, self.bias)


def use_blas_linears(module: nn.Module) -> int:
    """Turn every plain (or oneDNN) linear inside `module` into a `BlasLinear`, in place; returns how
    many (0 where the numpy path does not run here). Undo with `restore_blas_linears`."""
    if not blas_linear_supported():
        return 0
    clear_prepacked(module)
    count = 0
    for child in module.modules():
        if type(child) in (nn.Linear, OneDNNLinear, BlasLinear):
            child.__class__ = BlasLinear
            child.__dict__.pop("prepack", None)
            count += 1
    return count


def restore_blas_linears(module: nn.Module) -> int:
    """Back to plain `nn.Linear`; returns the count."""
    count = 0
    for child in module.modules():
        if type(child) is BlasLinear:
            child.__class__ = nn.Linear
            count += 1
    return count


@contextlib.contextmanager
def blas_threads(threads: int | None = None) -> Iterator[None]:
    """Inside the block, each `BlasLinear` GEMM runs on `threads` workers (default: torch's thread
    count), numpy's BLAS itself on one thread each. Without threadpoolctl, BLAS keeps its own
    threads and the GEMMs are not split."""
    global _workers, _pool
    info = blas_info()  # None without threadpoolctl
    if info is None:
        yield
        return
    from threadpoolctl import threadpool_limits  # present: blas_info found it

    workers = max(1, threads or torch.get_num_threads())
    saved = (_workers, _pool)
    pool = (
        ThreadPoolExecutor(max_workers=workers - 1, thread_name_prefix="pano3d-blas") if workers > 1 else None
    )
    _workers, _pool = workers, pool
    try:
        with threadpool_limits(limits={info["prefix"]: 1}):  # numpy's library only, not torch's MKL
            yield
    finally:
        _workers, _pool = saved
        if pool is not None:
            pool.shutdown(wait=True)


@contextlib.contextmanager
def single_worker() -> Iterator[None]:
    """Inside the block every `BlasLinear` GEMM runs whole on its calling thread (for callers that
    already run several threads of work, `pano3d.runtime.streams`)."""
    global _workers
    saved, _workers = _workers, 1
    try:
        yield
    finally:
        _workers = saved
