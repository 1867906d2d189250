"""What this CPU can do, for tests whose expectation depends on it (skip with the reason, never
assume a fast path: our machines are AVX2-only EPYCs, AVX-512-bf16 EPYCs or AMX Xeons).

Facts come from `torch.backends.cpu.get_cpu_capability()` (the ATen kernels torch dispatches to),
the /proc/cpuinfo flags (Linux) and probes of the code paths themselves.
"""

from __future__ import annotations

import functools

import pytest
import torch

from pano3d.utils.machine import cpu_model_and_flags


@functools.cache
def cpu_flags() -> frozenset[str]:
    return frozenset(cpu_model_and_flags()[1])


def describe() -> str:
    """e.g. 'AVX2 kernels; no avx512_bf16, no amx_bf16'."""
    flags = cpu_flags()
    listed = ", ".join(f if f in flags else f"no {f}" for f in ("avx512f", "avx512_bf16", "amx_bf16"))
    return f"torch {torch.backends.cpu.get_cpu_capability()} kernels; {listed}"


def has_native_bf16() -> bool:
    """bf16 arithmetic in hardware (AVX-512-bf16 or AMX); elsewhere bf16 is emulated and slow."""
    return bool({"avx512_bf16", "amx_bf16"} & cpu_flags())


@functools.cache
def onednn_bf16_linear() -> bool:
    from pano3d.layers.onednn_linear import onednn_linear_supported

    return onednn_linear_supported(torch.bfloat16)


@functools.cache
def bf16_autocast() -> bool:
    from pano3d.runtime.precision import probe_bf16

    return probe_bf16(torch.device("cpu"))


def skip_reason(what: str) -> str:
    return f"{what} is not available on this CPU ({describe()})"


needs_onednn_bf16 = pytest.mark.skipif(not onednn_bf16_linear(), reason=skip_reason("the bf16 oneDNN linear"))
needs_bf16_autocast = pytest.mark.skipif(not bf16_autocast(), reason=skip_reason("bf16 CPU autocast"))
needs_native_bf16 = pytest.mark.skipif(
    not has_native_bf16(), reason=skip_reason("native bf16 (AVX-512-bf16 / AMX)")
)
