"""All-to-all backbone (Pi3 architecture) against the official golden fixtures and its own invariants."""

from __future__ import annotations

import json
import math

import pytest
import torch
from safetensors.torch import load_file

from pano3d.backbones.all_to_all import (
    PRESETS,
    AllToAllBackbone,
    AllToAllBackboneConfig,
    all_to_all_preset,
    count_parameters_on_meta,
)
from pano3d.backbones.base import GeometryOutput
from pano3d.errors import UserError

OFFICIAL_PI3_PARAMETERS = 958_696_732
FIXTURE_TOLERANCE = 1e-4
OUTPUT_KEYS = ("local_points", "conf", "camera_poses")


def fixture_config(fixtures_dir) -> AllToAllBackboneConfig:
    """The tiny official model of the fixture, from the sizes recorded in its config.json."""
    sizes = json.loads((fixtures_dir / "pi3" / "config.json").read_text())["tiny_sizes"]
    assert sizes["camera_out_dim"] == sizes["camera_head_dim"]
    return AllToAllBackboneConfig(
        enc_embed_dim=sizes["enc_embed_dim"],
        enc_depth=sizes["enc_depth"],
        enc_num_heads=sizes["enc_num_heads"],
        dec_embed_dim=sizes["dec_embed_dim"],
        dec_depth=sizes["dec_depth"],
        dec_num_heads=sizes["dec_num_heads"],
        head_embed_dim=sizes["head_dec_embed_dim"],
        head_depth=sizes["head_depth"],
        head_num_heads=sizes["head_num_heads"],
        point_out_dim=sizes["point_conf_out_dim"],
        camera_out_dim=sizes["camera_out_dim"],
    )


@pytest.fixture(scope="module")
def fixture_model(request) -> AllToAllBackbone:
    fixtures_dir = request.config.rootpath / "tests" / "fixtures"
    model = AllToAllBackbone(fixture_config(fixtures_dir)).eval()
    model.load_state_dict(load_file(fixtures_dir / "pi3" / "model.safetensors"), strict=True)
    return model


@pytest.fixture(scope="module")
def golden(request) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    folder = request.config.rootpath / "tests" / "fixtures" / "pi3"
    return load_file(folder / "inputs.safetensors"), load_file(folder / "outputs.safetensors")


def relative_error(actual: torch.Tensor, expected: torch.Tensor) -> float:
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    return ((actual - expected).abs().max() / expected.abs().max()).item()


def test_fixture_config_has_official_parameter_count(fixtures_dir):
    expected = json.loads((fixtures_dir / "pi3" / "config.json").read_text())["n_params"]
    assert count_parameters_on_meta(fixture_config(fixtures_dir)) == expected


def test_official_preset_parameter_count_on_meta_device():
    assert count_parameters_on_meta(all_to_all_preset("official")) == OFFICIAL_PI3_PARAMETERS


def test_orig_outputs_match_official(fixture_model, golden):
    inputs, expected = golden
    with torch.no_grad():
        out = fixture_model(inputs["imgs"])
    for key in ("points", *OUTPUT_KEYS):
        assert relative_error(out.raw[key], expected[f"orig.{key}"]) <= FIXTURE_TOLERANCE, key


def test_intermediates_match_official(fixture_model, golden):
    inputs, expected = golden
    images = inputs["imgs"]
    B, N, _, H, W = images.shape
    grid = fixture_model.grid(H, W)
    with torch.no_grad():
        enc = fixture_model.encode(images)
        assert (
            relative_error(enc.flatten(0, 1), expected["orig.inter.encoder_patchtokens"]) <= FIXTURE_TOLERANCE
        )
        head_inputs = fixture_model.decode(enc, grid)
        assert relative_error(head_inputs.hidden, expected["orig.inter.decode_hidden"]) <= FIXTURE_TOLERANCE
        assert torch.equal(head_inputs.pos, expected["orig.inter.decode_pos"])
        for name in ("point", "conf", "camera"):
            decoder = getattr(fixture_model, f"{name}_decoder")
            # the plain position tensor (RoPE2D path) and the cached tables must both match
            for pos in (head_inputs.pos, head_inputs.frame_positions):
                hidden = decoder(head_inputs.hidden, pos)
                assert relative_error(hidden, expected[f"orig.inter.{name}_decoder"]) <= FIXTURE_TOLERANCE, (
                    name
                )


def test_permuted_and_single_frame_outputs_match_official(fixture_model, golden):
    inputs, expected = golden
    images = inputs["imgs"]
    with torch.no_grad():
        permuted = fixture_model(images[:, inputs["perm"]])
        single = fixture_model(images[:, 1:2])
    for key in OUTPUT_KEYS:
        assert relative_error(permuted.raw[key], expected[f"perm.{key}"]) <= FIXTURE_TOLERANCE, key
        assert relative_error(single.raw[key], expected[f"single1.{key}"]) <= FIXTURE_TOLERANCE, key


def test_geometry_output_contract(fixture_model, golden):
    inputs, expected = golden
    images = inputs["imgs"]
    B, N, _, H, W = images.shape
    with torch.no_grad():
        out = fixture_model(images)
    assert isinstance(out, GeometryOutput)
    assert out.conf.shape == (B, N, H, W)
    assert torch.allclose(out.conf, 1 + torch.exp(out.raw["conf"][..., 0]))
    assert (out.conf >= 1).all()
    assert out.points is out.raw["points"] and out.camera_poses is out.raw["camera_poses"]
    h, w = H // 14, W // 14
    enc = expected["orig.inter.encoder_patchtokens"].reshape(B, N, h, w, -1)
    dec = expected["orig.inter.decode_hidden"][:, 5:].reshape(B, N, h, w, -1)
    assert relative_error(out.enc_features, enc) <= FIXTURE_TOLERANCE
    assert relative_error(out.dec_features, dec) <= FIXTURE_TOLERANCE
    rotations = out.camera_poses[..., :3, :3]
    identity = torch.eye(3).expand_as(rotations)
    assert torch.allclose(rotations @ rotations.transpose(-1, -2), identity, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rotations), torch.ones(B, N), atol=1e-5)
    assert torch.equal(out.camera_poses[..., 3, :], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(B, N, 4))


def reinit_like_fixture(model: torch.nn.Module, generator: torch.Generator) -> None:
    """The fixture's re-init recipe: O(1) activations, so every layer (and frame mixing) matters."""
    with torch.no_grad():
        for name, param in model.named_parameters():
            noise = torch.randn(param.shape, generator=generator)
            if name.endswith(("cls_token", "pos_embed", "register_tokens", "register_token")):
                param.copy_(0.5 * noise)
            elif param.ndim >= 2:
                scale = 0.25 if name == "point_head.proj.weight" else 1.0
                param.copy_(scale * noise / math.sqrt(param[0].numel()))
            elif name.endswith("bias"):
                param.copy_(0.1 * noise)
            else:  # LayerNorm weights and LayerScale gammas
                param.copy_(1 + 0.1 * noise)


def test_permutation_equivariance_random_weights_and_inputs():
    model = AllToAllBackbone(all_to_all_preset("tiny")).eval()
    reinit_like_fixture(model, torch.Generator().manual_seed(3))
    images = torch.rand(2, 5, 3, 28, 42)
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        out = model(images)
        out_perm = model(images[:, perm])
        out_alone = model(images[:, :1])
    for key in OUTPUT_KEYS:
        assert relative_error(out_perm.raw[key], out.raw[key][:, perm]) <= 1e-5, key
    # the global layers do mix frames: a frame's output depends on the other frames
    assert (out_alone.raw["local_points"][:, 0] - out.raw["local_points"][:, 0]).abs().max() > 1e-3


@pytest.mark.parametrize("name", list(PRESETS))
def test_preset_output_shapes_on_meta_device(name):
    with torch.device("meta"):
        model = AllToAllBackbone(all_to_all_preset(name))
        out = model(torch.empty(1, 3, 3, 56, 70))
    c = all_to_all_preset(name)
    assert out.points.shape == out.local_points.shape == (1, 3, 56, 70, 3)
    assert out.conf.shape == (1, 3, 56, 70)
    assert out.raw["conf"].shape == (1, 3, 56, 70, 1)
    assert out.camera_poses.shape == (1, 3, 4, 4)
    assert out.enc_features.shape == (1, 3, 4, 5, c.enc_embed_dim)
    assert out.dec_features.shape == (1, 3, 4, 5, 2 * c.dec_embed_dim)


def test_tiny_preset_is_small_and_runs():
    config = all_to_all_preset("tiny")
    assert count_parameters_on_meta(config) < 2_000_000
    model = AllToAllBackbone(config).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 4, 3, 56, 70))
    assert torch.isfinite(out.points).all() and torch.isfinite(out.conf).all()


def test_gradients_flow_through_decoder_features():
    model = AllToAllBackbone(all_to_all_preset("tiny"))
    out = model(torch.rand(1, 2, 3, 28, 28))
    assert out.dec_features.requires_grad
    out.dec_features.square().mean().backward()
    assert model.decoder[0].attn.qkv.weight.grad is not None
    assert model.decoder[0].attn.qkv.weight.grad.abs().sum() > 0


def test_gradient_checkpointing_gives_the_same_gradients():
    model = AllToAllBackbone(all_to_all_preset("tiny")).train()
    reinit_like_fixture(model, torch.Generator().manual_seed(5))
    images = torch.rand(1, 2, 3, 28, 42)

    def gradients() -> dict[str, torch.Tensor]:
        model.zero_grad()
        out = model(images)
        (out.points.mean() + out.dec_features.square().mean() + out.raw["conf"].mean()).backward()
        return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}

    plain = gradients()
    model.set_gradient_checkpointing(True)
    checkpointed = gradients()
    assert plain.keys() == checkpointed.keys() and "encoder.blocks.0.attn.qkv.weight" in plain
    for name, grad in plain.items():
        assert torch.allclose(checkpointed[name], grad, rtol=1e-4, atol=1e-6), name


def test_heads_stay_fp32_under_bf16_autocast():
    model = AllToAllBackbone(all_to_all_preset("tiny")).eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(torch.rand(1, 2, 3, 28, 28))
    for key in ("points", *OUTPUT_KEYS):
        assert out.raw[key].dtype == torch.float32, key
    assert torch.isfinite(out.points).all()


def test_model_cast_to_bfloat16_runs_end_to_end():
    model = AllToAllBackbone(all_to_all_preset("tiny")).eval().to(torch.bfloat16)
    with torch.no_grad():
        out = model(torch.rand(1, 2, 3, 28, 28, dtype=torch.bfloat16))
    for key in ("points", *OUTPUT_KEYS):
        assert out.raw[key].dtype == torch.bfloat16 and torch.isfinite(out.raw[key]).all(), key


def test_pos_embed_resize_skipped_only_for_the_native_square_grid():
    encoder = AllToAllBackbone(all_to_all_preset("tiny")).encoder
    assert torch.equal(encoder.position_embedding(37, 37, torch.float32), encoder.pos_embed)
    resized = encoder.position_embedding(4, 5, torch.float32)
    assert resized.shape == (1, 1 + 20, encoder.pos_embed.shape[-1])
    assert torch.equal(resized[:, 0], encoder.pos_embed[:, 0])


def test_rejects_sizes_that_are_not_multiples_of_the_patch():
    model = AllToAllBackbone(all_to_all_preset("tiny"))
    with pytest.raises(ValueError, match="multiple of the patch size 14"):
        model(torch.rand(1, 1, 3, 30, 28))


def test_config_validation_and_unknown_preset():
    with pytest.raises(UserError, match="dec_embed_dim"):
        AllToAllBackboneConfig(dec_embed_dim=1000).validate()
    with pytest.raises(UserError, match="divisible by 4"):
        AllToAllBackboneConfig(head_embed_dim=60, head_num_heads=6).validate()
    with pytest.raises(UserError, match="allowed presets: tiny, small, base, official"):
        all_to_all_preset("huge")
