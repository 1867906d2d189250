import contextlib

import pytest
import torch

from pano3d.runtime import precision as autocast_module
from pano3d.runtime.precision import probe_bf16, resolve_precision
from support.cpu_capability import needs_bf16_autocast

CPU = torch.device("cpu")


def test_fp32_requested_means_no_autocast():
    precision = resolve_precision("fp32", CPU)
    assert precision.dtype is None and precision.name == "fp32"
    assert isinstance(precision.autocast(), contextlib.nullcontext)


def test_probe_failure_falls_back_to_fp32(monkeypatch):
    def broken_autocast(*args, **kwargs):
        raise RuntimeError("no bf16 kernels here")

    monkeypatch.setattr(autocast_module.torch, "autocast", broken_autocast)
    assert probe_bf16(CPU) is False
    assert resolve_precision("auto", CPU).name == "fp32"
    with pytest.warns(UserWarning, match="not supported"):
        assert resolve_precision("bf16", CPU).name == "fp32"


def test_probe_result_rejects_wrong_dtype(monkeypatch):
    monkeypatch.setattr(autocast_module.torch, "autocast", lambda *a, **k: contextlib.nullcontext())
    assert probe_bf16(CPU) is False  # matmul stays fp32 -> not bf16 autocast


@needs_bf16_autocast
def test_bf16_on_cpu_when_supported():
    precision = resolve_precision("auto", CPU)
    assert precision.name == "bf16"
    with precision.autocast():
        out = torch.ones(2, 2) @ torch.ones(2, 2)
    assert out.dtype == torch.bfloat16


def test_cuda_probe_respects_is_bf16_supported(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert probe_bf16(torch.device("cuda")) is False
    assert resolve_precision("auto", torch.device("cuda")).name == "fp32"
