"""OneDNNLinear: the oneDNN CPU inference path (dense or prepacked weights) computes what nn.Linear does."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from pano3d.layers import onednn_linear
from pano3d.layers.onednn_linear import OneDNNLinear, clear_prepacked, restore_linears, use_onednn_linears
from support.cpu_capability import needs_onednn_bf16

needs_onednn = pytest.mark.skipif(
    not onednn_linear.onednn_linear_supported(torch.float32), reason="oneDNN linear unavailable"
)


def _pair(bias: bool = True, prepack: bool = True) -> tuple[nn.Linear, OneDNNLinear]:
    torch.manual_seed(0)
    plain = nn.Linear(48, 40, bias=bias)
    packed = copy.deepcopy(plain)
    assert use_onednn_linears(packed, prepack=prepack) == 1
    return plain, packed


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).abs().max() / b.float().abs().max())


def _used_packed_path(module: nn.Module) -> bool:
    """Whether a prepacked weight copy is held for `module`."""
    return bool(onednn_linear._PREPACKED.get(module))


@needs_onednn
@pytest.mark.parametrize("prepack", [True, False])
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("shape", [(7, 48), (3, 5, 48), (2, 3, 4, 48)])
def test_fp32_matches_linear(shape, bias, prepack, monkeypatch):
    plain, packed = _pair(bias=bias, prepack=prepack)
    calls = []
    real = onednn_linear._onednn_matmul
    monkeypatch.setattr(onednn_linear, "_onednn_matmul", lambda *a: calls.append(1) or real(*a))
    x = torch.randn(*shape)
    with torch.inference_mode():
        want, got = plain(x), packed(x)
    assert got.shape == want.shape and got.dtype == torch.float32
    assert _rel(got, want) < 1e-5
    assert calls == [1]  # the oneDNN path ran
    assert _used_packed_path(packed) == prepack


@needs_onednn
@pytest.mark.parametrize("prepack", [True, False])
def test_non_contiguous_input_and_no_grad_mode(prepack):
    plain, packed = _pair(prepack=prepack)
    x = torch.randn(48, 9).t()  # (9, 48), transposed strides
    with torch.no_grad():
        assert _rel(packed(x), plain(x)) < 1e-5


@needs_onednn
@needs_onednn_bf16
def test_bf16_autocast_matches_autocast_linear():
    plain, packed = _pair()
    x = torch.randn(6, 48)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        want, got = plain(x), packed(x)
    assert got.dtype == want.dtype == torch.bfloat16
    assert _rel(got, want) < 1e-2
    assert torch.bfloat16 in onednn_linear._PREPACKED[packed]


def test_training_mode_uses_plain_path_with_gradients():
    plain, packed = _pair()
    x = torch.randn(4, 48, requires_grad=True)
    packed(x).square().sum().backward()
    grad_packed = packed.weight.grad.clone()
    plain(x).square().sum().backward()
    assert torch.equal(grad_packed, plain.weight.grad)
    assert not _used_packed_path(packed)


@needs_onednn
def test_prepacked_copy_follows_weight_changes():
    plain, packed = _pair()
    x = torch.randn(5, 48)
    with torch.no_grad():
        packed(x)
        packed.weight.mul_(2.0)  # in place: version counter bumps
        plain.weight.mul_(2.0)
        assert _rel(packed(x), plain(x)) < 1e-5
        other = nn.Linear(48, 40)
        packed.load_state_dict(other.state_dict())
        assert _rel(packed(x), other(x)) < 1e-5
        packed.load_state_dict(plain.state_dict(), assign=True)  # new tensors
        assert _rel(packed(x), plain(x)) < 1e-5


@needs_onednn
def test_conversion_keeps_state_dict_and_restore_undoes_it():
    torch.manual_seed(1)
    model = nn.Sequential(nn.Linear(8, 16), nn.GELU(), nn.Sequential(nn.Linear(16, 4)), nn.LayerNorm(4))
    keys = list(model.state_dict())
    assert use_onednn_linears(model, prepack=True) == 2
    assert all(type(m) is OneDNNLinear for m in (model[0], model[2][0]))
    assert list(model.state_dict()) == keys
    with torch.no_grad():
        model(torch.randn(3, 8))
    assert _used_packed_path(model[0])
    clone = copy.deepcopy(model)  # packed copies live outside the module: deepcopy works
    assert list(clone.state_dict()) == keys
    clear_prepacked(model)
    assert not _used_packed_path(model[0])
    assert use_onednn_linears(model, prepack=False) == 2 and not model[0].prepack
    assert restore_linears(model) == 2
    assert all(type(m) is nn.Linear for m in (model[0], model[2][0]))


def test_switch_off_by_environment(monkeypatch):
    monkeypatch.setenv("PANO3D_ONEDNN_LINEAR", "0")
    onednn_linear.onednn_linear_supported.cache_clear()
    try:
        model = nn.Sequential(nn.Linear(8, 8))
        assert use_onednn_linears(model) == 0
        assert type(model[0]) is nn.Linear
    finally:
        monkeypatch.delenv("PANO3D_ONEDNN_LINEAR")
        onednn_linear.onednn_linear_supported.cache_clear()


@needs_onednn
def test_other_dtypes_fall_back():
    plain, packed = _pair()
    plain, packed = plain.double(), packed.double()
    x = torch.randn(3, 48, dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(packed(x), plain(x))
    assert not _used_packed_path(packed)


@needs_onednn
@pytest.mark.parametrize("dtype", [None, pytest.param(torch.bfloat16, marks=needs_onednn_bf16)])
def test_inference_context_prepacks_under_bf16_only_and_frees_on_exit(dtype):
    if dtype is not None and not onednn_linear.onednn_linear_supported(dtype):
        pytest.skip("bf16 oneDNN linear unavailable on this CPU")
    torch.manual_seed(2)
    model = nn.Sequential(nn.Linear(8, 8))
    x = torch.randn(2, 8)
    with pytest.raises(RuntimeError, match="boom"):
        with onednn_linear.onednn_inference(model, torch.device("cpu"), dtype), torch.no_grad():
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype is not None):
                model(x)
            assert type(model[0]) is OneDNNLinear and _used_packed_path(model[0]) == (dtype is not None)
            raise RuntimeError("boom")
    assert not _used_packed_path(model[0])
