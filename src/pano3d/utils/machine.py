"""Facts about the machine, recorded next to every benchmark number."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model_and_flags() -> tuple[str, list[str]]:
    model, flags = platform.processor() or "unknown", []
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name") and model in ("unknown", "", "x86_64"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = line.split(":", 1)[1].split()
    return model, flags


def cpu_kind(flags: list[str] | None = None) -> str:
    """A short name of the CPU's fastest matrix / SIMD path, for keying per-CPU results:
    "amx", "avx512bf16", "avx512", "avx2" or "generic" (x86 flags; other CPUs are "generic")."""
    flags = set(cpu_model_and_flags()[1] if flags is None else flags)
    for kind, needed in (("amx", "amx_tile"), ("avx512bf16", "avx512_bf16"), ("avx512", "avx512f")):
        if needed in flags:
            return kind
    return "avx2" if {"avx2", "fma"} <= flags else "generic"


def machine_info() -> dict:
    """CPU model, the SIMD / matrix flags that matter for speed, library versions and threads."""
    import numpy as np
    import torch

    model, flags = cpu_model_and_flags()
    interesting = sorted(f for f in flags if f.startswith(("avx512", "amx", "avx2", "fma")))
    return {
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "cpu_flags": interesting,
        "cpu_kind": cpu_kind(flags),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
