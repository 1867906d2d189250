"""Feature bridge (E+F -> G) and pixel-shuffle upscaler (G -> M at 4x the patch grid)."""

from __future__ import annotations

import pytest
import torch

from pano3d.heads import FeatureBridge, PixelShuffleUpscaler, pixel_shuffle_channels_last


def test_channels_last_pixel_shuffle_matches_torch():
    x = torch.randn(2, 3, 5, 4 * 6)
    ours = pixel_shuffle_channels_last(x, 2)
    reference = torch.pixel_shuffle(x.permute(0, 3, 1, 2), 2).permute(0, 2, 3, 1)
    assert torch.equal(ours, reference)


@pytest.mark.parametrize("grid", [(3, 4), (27, 37), (24, 32)])
def test_upscaler_gives_four_times_the_patch_grid(grid):
    up = PixelShuffleUpscaler(16, 8)
    out = up(torch.randn(1, 2, *grid, 16))
    assert out.shape == (1, 2, 4 * grid[0], 4 * grid[1], 8)


@pytest.mark.parametrize("mode, in_dim", [("E+F", 5 + 7), ("E", 5), ("F", 7)])
def test_feature_modes_use_the_named_inputs(mode, in_dim):
    bridge = FeatureBridge(5, 7, 12, 4, 20, mode)
    assert bridge.mlp.fc1.in_features == in_dim
    enc = torch.randn(2, 3, 2, 3, 5, requires_grad=True)
    dec = torch.randn(2, 3, 2, 3, 7, requires_grad=True)
    tokens, mask_features = bridge(enc, dec)
    assert tokens.shape == (2, 3, 2, 3, 12)
    assert mask_features.shape == (2, 3, 8, 12, 4)
    (tokens.sum() + mask_features.sum()).backward()
    assert (enc.grad is not None) == ("E" in mode)
    assert (dec.grad is not None) == ("F" in mode)


def test_bridge_is_per_frame_and_per_token():
    """Each token of G depends only on the same token of E and F (an MLP, no mixing)."""
    bridge = FeatureBridge(4, 4, 8, 4, 8)
    enc, dec = torch.randn(1, 2, 3, 3, 4), torch.randn(1, 2, 3, 3, 4)
    tokens, _ = bridge(enc, dec)
    enc2 = enc.clone()
    enc2[0, 1, 2, 2] += 1.0
    tokens2, mask2 = bridge(enc2, dec)
    changed = (tokens2 - tokens).abs().sum(-1) > 0
    assert changed.sum() == 1 and changed[0, 1, 2, 2]
    # the upscaled features of that token are its 4x4 block
    _, mask1 = bridge(enc, dec)
    changed_px = (mask2 - mask1).abs().sum(-1) > 0
    assert changed_px[0, 1, 8:12, 8:12].all() and changed_px.sum() == 16


def test_mismatched_grids_are_rejected():
    bridge = FeatureBridge(4, 4, 8, 4, 8)
    with pytest.raises(ValueError, match="must share"):
        bridge(torch.randn(1, 2, 3, 3, 4), torch.randn(1, 2, 3, 4, 4))
