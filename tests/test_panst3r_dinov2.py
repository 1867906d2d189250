"""DINOv2 in the Hugging Face layout: same outputs as transformers' Dinov2Model, both key spellings."""

from __future__ import annotations

import json

import pytest
import torch

from pano3d.panst3r.config import Dinov2Config
from pano3d.panst3r.dinov2 import Dinov2Model, canonical_dinov2_keys
from support.panst3r_support import FIXTURE


def _tiny() -> Dinov2Config:
    return Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2)


def test_v5_attention_keys_are_renamed():
    state = {
        "dino_encoder.dinov2.encoder.layer.3.attention.q_proj.weight": 1,
        "dino_encoder.dinov2.encoder.layer.3.attention.o_proj.bias": 2,
        "dino_encoder.dinov2.encoder.layer.3.attention.attention.key.bias": 3,
        "panoptic_decoder.mask_transformer.self_attn_layers.0.self_attn.out_proj.bias": 4,
    }
    assert list(canonical_dinov2_keys(state)) == [
        "dino_encoder.dinov2.encoder.layer.3.attention.attention.query.weight",
        "dino_encoder.dinov2.encoder.layer.3.attention.output.dense.bias",
        "dino_encoder.dinov2.encoder.layer.3.attention.attention.key.bias",
        "panoptic_decoder.mask_transformer.self_attn_layers.0.self_attn.out_proj.bias",
    ]


@pytest.mark.parametrize("grid", [(37, 37), (4, 6), (6, 4)])
def test_matches_transformers(grid):
    transformers = pytest.importorskip("transformers")
    hf_config = transformers.Dinov2Config(**json.loads((FIXTURE / "dinov2_config.json").read_text()))
    torch.manual_seed(0)
    reference = transformers.Dinov2Model(hf_config).eval()
    with torch.no_grad():
        for p in reference.parameters():
            p.add_(0.1 * torch.randn_like(p))
    ours = Dinov2Model(_tiny()).eval()
    # whatever spelling the installed transformers uses, the canonical keys load strictly
    ours.load_state_dict(canonical_dinov2_keys(reference.state_dict()), strict=True)
    pixels = torch.randn(2, 3, grid[0] * 14, grid[1] * 14)
    with torch.no_grad():
        want = reference(pixel_values=pixels).last_hidden_state
        got = ours(pixels)
    assert torch.allclose(got, want, rtol=1e-4, atol=1e-5)
