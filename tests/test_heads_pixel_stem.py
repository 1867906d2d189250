"""The optional pixel stem: shapes, zero-initialised projections, and its effect once trained."""

from __future__ import annotations

import torch

from pano3d.heads.bridge import PixelShuffleUpscaler
from pano3d.heads.config import HeadConfig
from pano3d.heads.pixel_stem import PixelStem
from pano3d.heads.segmentation_head import Pano3DHead


def test_stem_shapes_for_patch_16_and_patch_14_grids():
    stem = PixelStem(channels=8, out_dim=12)
    images = torch.rand(2, 3, 3, 64, 96)
    skips = stem(images, [(8, 12), (16, 24)])  # patch 16: exactly strides 8 and 4
    assert [tuple(s.shape) for s in skips] == [(2, 3, 8, 12, 12), (2, 3, 16, 24, 12)]
    skips = stem(torch.rand(1, 2, 3, 56, 56), [(8, 8), (16, 16)])  # patch 14: resized maps
    assert [tuple(s.shape) for s in skips] == [(1, 2, 8, 8, 12), (1, 2, 16, 16, 12)]


def test_fresh_stem_leaves_the_mask_features_unchanged():
    cfg = HeadConfig(bridge_hidden_dim=16, hidden_dim=8, mask_dim=8, num_heads=2, ffn_dim=16, num_layers=1,
                     num_queries=3, num_classes=4, text_dim=8)  # fmt: skip
    plain = Pano3DHead(cfg, 6, 10)
    torch.manual_seed(1)
    with_stem = Pano3DHead(HeadConfig(**{**cfg.__dict__, "stem_channels": 8}), 6, 10)
    with_stem.load_state_dict(plain.state_dict(), strict=False)
    enc, dec, images = torch.randn(1, 2, 3, 4, 6), torch.randn(1, 2, 3, 4, 10), torch.rand(1, 2, 3, 48, 64)
    _, m_plain = plain.features(enc, dec)
    _, m_stem = with_stem.features(enc, dec, images)
    assert torch.equal(m_plain, m_stem)


def test_stem_gradient_reaches_the_convolutions_and_changes_the_output():
    up = PixelShuffleUpscaler(8, 4)
    stem = PixelStem(channels=8, out_dim=4)
    tokens = torch.randn(1, 1, 3, 4, 8)
    images = torch.rand(1, 1, 3, 48, 64)
    out = up(tokens, stem(images, up.stage_sizes(3, 4)))
    out.square().sum().backward()
    assert stem.project4.weight.grad.abs().sum() > 0
    # zero projections: no gradient can reach the convolutions yet
    assert stem.stride2[0].weight.grad is None or stem.stride2[0].weight.grad.abs().sum() == 0
    with torch.no_grad():
        stem.project4.weight.normal_()
    assert not torch.allclose(up(tokens, stem(images, up.stage_sizes(3, 4))), up(tokens))


def test_head_with_stem_needs_images():
    cfg = HeadConfig(bridge_hidden_dim=16, hidden_dim=8, mask_dim=8, num_heads=2, ffn_dim=16, num_layers=1,
                     num_queries=3, num_classes=4, text_dim=8, stem_channels=8)  # fmt: skip
    head = Pano3DHead(cfg, 6, 10)
    try:
        head(torch.randn(1, 1, 3, 4, 6), torch.randn(1, 1, 3, 4, 10))
    except ValueError as exc:
        assert "pixel stem" in str(exc)
    else:
        raise AssertionError("expected a ValueError")
