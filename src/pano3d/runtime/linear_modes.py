"""How a module's linear layers compute during a CPU inference run: MKL, oneDNN, numpy's BLAS, int8.

- `mkl`: plain `nn.Linear` (torch's float32 `F.linear`, MKL sgemm on CPU).
- `onednn`: `OneDNNLinear` (same parameters, `pano3d.layers.onednn_linear`); `prepack=True`
  keeps a reordered weight copy for the run (pays off under bf16 only, docs/performance.md §1b).
- `numpy`: `BlasLinear` (same parameters, `pano3d.layers.blas_linear`): float32 GEMMs by numpy's
  BLAS (OpenBLAS in numpy's wheels), its thread pool held at torch's thread count for the run.
- `int8`: dynamic int8 quantization of the linears inside the transformer blocks (weights
  per output channel, activations per tensor, quantized at every call): torch's
  `torch.ao.nn.quantized.dynamic.Linear` (fbgemm / onednn engine). The other linears (heads,
  embeddings, the class head) stay float32. The quantized layers replace the originals for the
  duration of the run only and the originals are put back afterwards, parameters untouched.

`linear_mode(module, mode)` is a context manager; on exit the module is as before (its linears
are left `OneDNNLinear` after an `onednn` run, which is the same function as `nn.Linear`).
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Iterator

import torch
from torch import nn
from torch.ao.nn.quantized import dynamic as quantized_dynamic
from torch.ao.quantization import per_channel_dynamic_qconfig

from pano3d.layers.blas_linear import (
    BlasLinear,
    blas_linear_supported,
    blas_threads,
    restore_blas_linears,
    use_blas_linears,
)
from pano3d.layers.onednn_linear import (
    OneDNNLinear,
    clear_prepacked,
    onednn_linear_supported,
    restore_linears,
    use_onednn_linears,
)
from pano3d.runtime.workload import is_block

LINEAR_MODES = ("mkl", "onednn", "numpy", "int8")


FLOAT32_KERNELS = ("mkl", "onednn", "numpy")


def float32_kernels() -> list[str]:
    """The float32 linear kernels (`FLOAT32_KERNELS`) that run on this machine; `mkl` always does."""
    runs = {"mkl": True, "onednn": onednn_linear_supported(torch.float32), "numpy": blas_linear_supported()}
    return [k for k in FLOAT32_KERNELS if runs[k]]


@functools.cache
def int8_supported() -> bool:
    """Whether torch's dynamic int8 linear runs here (a quantized engine is built in)."""
    engines = [e for e in torch.backends.quantized.supported_engines if e != "none"]
    if not engines:
        return False
    try:
        with contextlib.ExitStack() as stack:
            layer = nn.Sequential(nn.Linear(8, 8))
            stack.enter_context(int8_linears(layer, blocks_only=False))
            with torch.inference_mode():
                out = layer(torch.ones(2, 8))
        return bool(torch.isfinite(out).all())
    except Exception:  # no kernel for this CPU / build
        return False


def _quantized_copy(linear: nn.Linear) -> nn.Module:
    original_class = linear.__class__
    linear.__class__ = nn.Linear  # from_float accepts the exact float classes only
    linear.qconfig = per_channel_dynamic_qconfig
    try:
        with warnings.catch_warnings():  # torch 2.13 marks the quantized tensor API deprecated
            warnings.simplefilter("ignore")
            return quantized_dynamic.Linear.from_float(linear)
    finally:
        linear.__class__ = original_class
        del linear.qconfig


def _block_linears(module: nn.Module, blocks_only: bool) -> list[tuple[nn.Module, str, nn.Linear]]:
    """(parent, attribute, linear) for every float linear to quantize inside `module`."""
    scopes = [m for m in module.modules() if is_block(m)] if blocks_only else [module]
    found, seen = [], set()
    for scope in scopes:
        for parent in scope.modules():
            for name, child in parent.named_children():
                if type(child) in (nn.Linear, OneDNNLinear, BlasLinear) and id(child) not in seen:
                    seen.add(id(child))
                    found.append((parent, name, child))
    return found


@contextlib.contextmanager
def int8_linears(module: nn.Module, blocks_only: bool = True) -> Iterator[int]:
    """Swap the transformer-block linears of `module` (all its linears if not `blocks_only`) for
    dynamic int8 ones; yields how many; restores the float layers on exit."""
    swapped = []
    try:
        for parent, name, linear in _block_linears(module, blocks_only):
            setattr(parent, name, _quantized_copy(linear))
            swapped.append((parent, name, linear))
        yield len(swapped)
    finally:
        for parent, name, linear in reversed(swapped):
            setattr(parent, name, linear)


@contextlib.contextmanager
def linear_mode(module: nn.Module, mode: str, prepack: bool = False) -> Iterator[None]:
    """Run `module`'s linears as `mode` (see the module doc) inside the context."""
    if mode not in LINEAR_MODES:
        raise ValueError(f"linear mode {mode!r}; expected one of {LINEAR_MODES}")
    restore_blas_linears(module)
    if mode == "mkl":
        restore_linears(module)
        yield
        return
    if mode == "int8":
        restore_linears(module)
        with int8_linears(module):
            yield
        return
    if mode == "numpy":
        restore_linears(module)
        use_blas_linears(module)
        try:
            with blas_threads():
                yield
        finally:
            restore_blas_linears(module)
        return
    use_onednn_linears(module, prepack=prepack)
    try:
        yield
    finally:
        clear_prepacked(module)
