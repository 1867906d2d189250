"""Gradient scaling: identity forward, gradient x gamma backward, only on the path through the bridge."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pano3d.heads import FeatureBridge, HeadConfig, Pano3DHead, scale_gradient

TINY = dict(bridge_hidden_dim=16, hidden_dim=16, mask_dim=8, num_heads=2, ffn_dim=32, num_layers=2)


def test_identity_forward_and_scaled_backward():
    x = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    y = scale_gradient(x, 0.25)
    assert torch.equal(y, x)
    y.backward(torch.ones_like(y))
    assert torch.equal(x.grad, torch.full_like(x, 0.25))


def test_gamma_zero_blocks_gradient_and_one_is_a_no_op():
    x = torch.randn(5, requires_grad=True)
    assert scale_gradient(x, 1.0) is x
    scale_gradient(x, 0.0).sum().backward()
    assert torch.count_nonzero(x.grad) == 0


def _segmentation_loss_gradients(gamma: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradients of a segmentation-only loss w.r.t. E and F through the full head (float64)."""
    torch.manual_seed(seed)
    head = Pano3DHead(HeadConfig(**TINY, num_queries=4, num_classes=3, text_dim=8, grad_scale=gamma), 6, 10)
    head = head.double()
    enc = torch.randn(1, 2, 3, 4, 6, dtype=torch.float64, requires_grad=True)
    dec = torch.randn(1, 2, 3, 4, 10, dtype=torch.float64, requires_grad=True)
    out = head(enc, dec)
    loss = out.mask_logits.square().mean() + out.class_logits.logsumexp(-1).sum()
    loss = loss + sum(m.mean() for _, m in out.aux)
    loss.backward()
    return enc.grad, dec.grad


@settings(max_examples=5, deadline=None)
@given(gamma=st.sampled_from([0.0, 0.1, 0.5, 2.0, 0.37]), seed=st.integers(0, 2**16))
def test_gradient_into_decoder_features_is_exactly_gamma_times_unscaled(gamma, seed):
    enc_scaled, dec_scaled = _segmentation_loss_gradients(gamma, seed)
    enc_plain, dec_plain = _segmentation_loss_gradients(1.0, seed)
    assert torch.count_nonzero(dec_plain) > 0
    assert torch.equal(dec_scaled, dec_plain * gamma)
    # the encoder branch is not scaled
    assert torch.equal(enc_scaled, enc_plain)


def test_geometry_gradient_untouched_and_segmentation_gradient_scaled():
    torch.manual_seed(0)
    geometry_decoder = torch.nn.Linear(4, 6).double()
    bridge = FeatureBridge(3, 6, 8, 4, 8, "E+F", grad_scale=0.1).double()
    enc = torch.randn(1, 2, 2, 2, 3, dtype=torch.float64)
    inputs = torch.randn(1, 2, 2, 2, 4, dtype=torch.float64)

    def grads(use_geo: bool, use_seg: bool) -> torch.Tensor:
        geometry_decoder.zero_grad()
        dec = geometry_decoder(inputs)
        loss = dec.new_zeros(())
        if use_geo:
            loss = loss + dec.square().sum()
        if use_seg:
            tokens, mask_features = bridge(enc, dec)
            loss = loss + tokens.sin().sum() + mask_features.cos().sum()
        loss.backward()
        return geometry_decoder.weight.grad.clone()

    geo_only = grads(True, False)
    seg_only = grads(False, True)
    both = grads(True, True)
    bridge.grad_scale = 1.0
    seg_unscaled = grads(False, True)
    # exact at F (see above); here the scaled gradient has gone through one more matmul
    torch.testing.assert_close(seg_only, 0.1 * seg_unscaled, rtol=1e-13, atol=0)
    assert not torch.allclose(seg_only, seg_unscaled)
    torch.testing.assert_close(both, geo_only + seg_only, rtol=1e-13, atol=0)
