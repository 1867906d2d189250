"""BlasLinear: numpy's BLAS computes what nn.Linear does, and only where it may."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from pano3d.layers import blas_linear
from pano3d.layers.blas_linear import BlasLinear, blas_threads, restore_blas_linears, use_blas_linears
from pano3d.runtime.linear_modes import linear_mode

needs_blas = pytest.mark.skipif(not blas_linear.blas_linear_supported(), reason="numpy BLAS path unavailable")


def _pair(bias: bool = True) -> tuple[nn.Linear, BlasLinear]:
    torch.manual_seed(0)
    plain = nn.Linear(48, 40, bias=bias)
    fast = copy.deepcopy(plain)
    assert use_blas_linears(fast) == 1
    return plain, fast


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def _count_calls(monkeypatch) -> list:
    calls = []
    real = blas_linear._blas_linear
    monkeypatch.setattr(blas_linear, "_blas_linear", lambda *a: calls.append(1) or real(*a))
    return calls


@needs_blas
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("shape", [(7, 48), (3, 5, 48), (2, 3, 4, 48)])
def test_fp32_inference_matches_linear(shape, bias, monkeypatch):
    plain, fast = _pair(bias=bias)
    calls = _count_calls(monkeypatch)
    x = torch.randn(*shape)
    with torch.inference_mode():
        want, got = plain(x), fast(x)
    assert got.shape == want.shape and got.dtype == torch.float32
    assert _rel(got, want) < 1e-5
    assert calls == [1]


@needs_blas
def test_non_contiguous_input_under_no_grad(monkeypatch):
    plain, fast = _pair()
    calls = _count_calls(monkeypatch)
    x = torch.randn(48, 9).t()
    with torch.no_grad():
        assert _rel(fast(x), plain(x)) < 1e-5
    assert calls == [1]


@needs_blas
def test_gradients_autocast_and_other_dtypes_take_the_plain_path(monkeypatch):
    plain, fast = _pair()
    calls = _count_calls(monkeypatch)
    x = torch.randn(4, 48, requires_grad=True)
    fast(x).square().sum().backward()
    grad_fast = fast.weight.grad.clone()
    plain(x).square().sum().backward()
    assert torch.allclose(grad_fast, plain.weight.grad)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert fast(torch.randn(4, 48)).dtype == torch.bfloat16
    with torch.inference_mode():
        assert fast.double()(torch.randn(4, 48, dtype=torch.float64)).dtype == torch.float64
    assert calls == []


@needs_blas
def test_linear_mode_numpy_restores_the_module_and_its_state(monkeypatch):
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(16, 32), nn.GELU(), nn.Linear(32, 8))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    x = torch.randn(5, 16)
    with torch.inference_mode():
        want = model(x)
        calls = _count_calls(monkeypatch)
        with linear_mode(model, "numpy"):
            assert all(type(m) is BlasLinear for m in model if isinstance(m, nn.Linear))
            got = model(x)
    assert calls == [1, 1] and _rel(got, want) < 1e-5
    assert all(type(m) in (nn.Linear, nn.GELU) for m in model)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_restore_without_conversion_is_a_no_op():
    model = nn.Sequential(nn.Linear(4, 4))
    assert restore_blas_linears(model) == 0 and type(model[0]) is nn.Linear


def test_blas_threads_holds_the_pool_at_the_requested_count():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    if blas_linear.blas_info() is None:
        pytest.skip("numpy has no BLAS thread pool threadpoolctl can see")
    with blas_threads(1):
        pools = [p for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]
        assert pools and all(p["num_threads"] == 1 for p in pools)


@pytest.mark.parametrize("rows, workers, count", [(100, 4, 1), (256, 2, 2), (1000, 3, 3), (300, 8, 2)])
def test_row_blocks_cover_every_row_once(rows, workers, count):
    blocks = blas_linear._row_blocks(rows, workers)
    assert len(blocks) == count
    assert blocks[0][0] == 0 and blocks[-1][1] == rows
    assert all(a[1] == b[0] for a, b in zip(blocks, blocks[1:]))


@needs_blas
def test_gemms_split_over_workers_equal_the_single_call(monkeypatch):
    pytest.importorskip("threadpoolctl")
    torch.manual_seed(0)
    layer = nn.Linear(64, 96)
    x = torch.randn(2, 300, 64)
    with torch.inference_mode():
        want = layer(x)
        use_blas_linears(layer)
        splits = []
        real = blas_linear._row_blocks
        monkeypatch.setattr(blas_linear, "_row_blocks", lambda r, w: splits.append(real(r, w)) or splits[-1])
        with blas_threads(3):
            got = layer(x)
    assert len(splits[0]) == 3  # 600 rows over 3 workers
    assert _rel(got, want) < 1e-5
    assert blas_linear._pool is None and blas_linear._workers == 1  # restored on exit
