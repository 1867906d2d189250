"""Online memory backbone (MUSt3R architecture) against the official golden fixtures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from pano3d.backbones.online import Memory, OnlineBackbone, online_preset, select_views
from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.convert.must3r import config_from_constructors
from pano3d.geometry.cameras import camera_poses_from_pointmaps, estimate_focal

FIXTURES = Path(__file__).parent / "fixtures" / "must3r"


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b| (pointmaps reach ~60 through expm1, so errors are relative)."""
    assert a.shape == b.shape, (a.shape, b.shape)
    return float((a.double() - b.double()).abs().max() / b.double().abs().max().clamp(min=1e-12))


def fixture_model(variant: str = "kv_fb") -> OnlineBackbone:
    """The fixture's tiny model, built from its constructor strings and the safetensors weights."""
    args = json.loads((FIXTURES / "args.json").read_text())
    decoder_text = args[
        "checkpoint_args.decoder" if variant == "kv_fb" else "nofb_variant.checkpoint_args.decoder"
    ]
    config = config_from_constructors(args["checkpoint_args.encoder"], decoder_text)
    model = OnlineBackbone(config).eval()
    encoder = load_file(FIXTURES / "encoder.safetensors")
    decoder = load_file(FIXTURES / "decoder.safetensors")
    if variant != "kv_fb":
        decoder = {k: v for k, v in decoder.items() if not k.startswith("feedback_")}
    state = {
        **{f"encoder.{k}": v for k, v in encoder.items()},
        **{f"decoder.{k}": v for k, v in decoder.items()},
    }
    model.load_state_dict(state, strict=True)
    return model


@pytest.fixture(scope="module")
def model() -> OnlineBackbone:
    return fixture_model("kv_fb")


@pytest.fixture(scope="module")
def inputs() -> dict[str, torch.Tensor]:
    return load_file(FIXTURES / "inputs.safetensors")


@pytest.fixture(scope="module")
def sq64(model, inputs):
    with torch.no_grad():
        enc = model.encode_normalized(inputs["sq64.img"][None])
    return enc.tokens, enc.pos, inputs["sq64.true_shape"][None]


def test_encoder_matches_official_for_every_image_set(model, inputs):
    expected = load_file(FIXTURES / "encoder_outputs.safetensors")
    sq224 = inputs["sq224.u8"].float().div(255).sub(0.5).div(0.5)
    images = {
        "sq64": inputs["sq64.img"],
        "land48x64": inputs["land48x64.img"],
        "port64x48": inputs["port64x48.img"],
        "sq224": sq224,
    }
    with torch.no_grad():
        for name, img in images.items():
            enc = model.encode_normalized(img[None])
            assert rel_err(enc.tokens[0], expected[f"{name}.x"]) < 1e-4, name
            assert torch.equal(enc.pos[0], expected[f"{name}.pos"]), name
            assert enc.grid == (img.shape[-2] // 16, img.shape[-1] // 16)


def test_encode_takes_unit_range_images(model, inputs):
    u8 = inputs["sq64.u8"][None]
    with torch.no_grad():
        a = model.encode(u8.float() / 255).tokens
        b = model.encode_normalized(inputs["sq64.img"][None]).tokens
    assert rel_err(a, b) < 1e-5


def _check_call(expected, call, memory, raw, feats, with_memory=True):
    assert rel_err(raw, expected[f"{call}.raw"]) < 1e-4
    for j, feat in enumerate(feats):
        assert rel_err(feat, expected[f"{call}.feats.{j}"]) < 1e-4, j
    pred = postprocess_raw(raw)
    assert rel_err(pred["points"], expected[f"{call}.pts3d"]) < 1e-4
    assert rel_err(pred["conf"], expected[f"{call}.conf"]) < 1e-4
    poses = camera_poses_from_pointmaps(pred["local_points"], pred["points"], pred["conf"])
    assert (poses - expected[f"{call}.c2w"]).abs().max() < 1e-4
    # random weights give a degenerate focal (~0, clipped); compare absolutely
    assert (estimate_focal(pred["local_points"]) - expected[f"{call}.focal"]).abs().max() < 1e-4
    if with_memory:
        for layer in range(3):
            assert rel_err(memory.layer(layer), expected[f"{call}.mem.{layer}"]) < 1e-4
        assert torch.equal(memory.labels, expected[f"{call}.mem_labels"])
        assert list(memory.counters) == expected[f"{call}.mem_counters"].tolist()


def test_three_call_sequence_kv_feedback(model, sq64):
    expected = load_file(FIXTURES / "decoder_sequence_kv_fb.safetensors")
    X, P, T = sq64
    with torch.no_grad():
        mem1, raw1, feats1 = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3], None, return_feats=True)
        _check_call(expected, "call1", mem1, raw1, feats1)
        mem2, raw2, feats2 = model.decode(X[:, 3:4], P[:, 3:4], T[:, 3:4], mem1, return_feats=True)
        _check_call(expected, "call2", mem2, raw2, feats2)
        before = [mem2.layer(i).clone() for i in range(3)]
        mem3, raw3, feats3 = model.decode(
            X[:, 3:5], P[:, 3:5], T[:, 3:5], mem2, render=True, return_feats=True
        )
        _check_call(expected, "call3", mem3, raw3, feats3, with_memory=False)
        assert rel_err(postprocess_raw(raw3)["local_points"], expected["call3.pts3d_local"]) < 1e-4
        # the first memory is still valid after the second update appended into shared buffers
        _check_call(expected, "call1", mem1, raw1, feats1)
    assert mem3 is mem2
    assert all(torch.equal(a, mem2.layer(i)) for i, a in enumerate(before))


def test_single_image_initialisation_attends_to_itself(model, sq64):
    expected = load_file(FIXTURES / "decoder_sequence_kv_fb.safetensors")
    X, P, T = sq64
    with torch.no_grad():
        memory, raw = model.decode(X[:, 0:1], P[:, 0:1], T[:, 0:1], None)
    assert rel_err(raw, expected["single_init.raw"]) < 1e-4
    assert memory.counters == (1, 1, 16)


def test_sequence_without_feedback_norm_y_memory(sq64):
    model = fixture_model("nofb")
    assert model.decoder.feedback_layer is None and model.config.memory_mode == "norm_y"
    expected = load_file(FIXTURES / "decoder_sequence_nofb_normy.safetensors")
    X, P, T = sq64
    with torch.no_grad():
        mem1, _ = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3], None)
        mem2, raw2 = model.decode(X[:, 3:4], P[:, 3:4], T[:, 3:4], mem1)
        _, raw3 = model.decode(X[:, 3:5], P[:, 3:5], T[:, 3:5], mem2, render=True)
    for layer in range(3):
        assert rel_err(mem1.layer(layer), expected[f"call1.mem.{layer}"]) < 1e-4
        assert rel_err(mem2.layer(layer), expected[f"call2.mem.{layer}"]) < 1e-4
    assert torch.equal(mem2.labels, expected["call2.mem_labels"])
    assert list(mem2.counters) == expected["call2.mem_counters"].tolist()
    assert rel_err(raw2, expected["call2.raw"]) < 1e-4
    assert rel_err(raw3, expected["call3.raw"]) < 1e-4
    pred = postprocess_raw(raw3)
    for ours, theirs in (("points", "pts3d"), ("local_points", "pts3d_local"), ("conf", "conf")):
        assert rel_err(pred[ours], expected[f"call3.{theirs}"]) < 1e-4


@pytest.mark.parametrize("mode", ["norm_y", "raw"])
def test_memory_modes_give_the_same_outputs(model, sq64, mode):
    X, P, T = sq64
    other = fixture_model("kv_fb")
    other.decoder.set_memory_mode(mode)
    with torch.no_grad():
        mem_a, _ = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3])
        mem_b, _ = other.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3])
        _, raw_a = model.decode(X[:, 3:5], P[:, 3:5], T[:, 3:5], mem_a, render=True)
        _, raw_b = other.decode(X[:, 3:5], P[:, 3:5], T[:, 3:5], mem_b, render=True)
    assert mem_b.token_dim == 32
    assert rel_err(raw_b, raw_a) < 1e-5


def test_landscape_calls_and_224_render(model, inputs):
    expected = load_file(FIXTURES / "decoder_nonsquare_and_224.safetensors")
    with torch.no_grad():
        land = model.encode_normalized(inputs["land48x64.img"][None])
        XL, PL, TL = land.tokens, land.pos, inputs["land48x64.true_shape"][None]
        m1, r1 = model.decode(XL[:, 0:2], PL[:, 0:2], TL[:, 0:2], None)
        _, r2, f2 = model.decode(XL[:, 2:3], PL[:, 2:3], TL[:, 2:3], m1, render=True, return_feats=True)
        assert rel_err(r1, expected["land.call1.raw"]) < 1e-4
        assert r2.shape == (1, 1, 48, 64, 7)
        _check_call(expected, "land.call2", None, r2, f2, with_memory=False)
        assert rel_err(postprocess_raw(r2)["local_points"], expected["land.call2.pts3d_local"]) < 1e-4

        sq = model.encode_normalized(inputs["sq64.img"][None])
        img224 = inputs["sq224.u8"].float().div(255).sub(0.5).div(0.5)
        big = model.encode_normalized(img224[None])
        m, _ = model.decode(sq.tokens[:, 0:1], sq.pos[:, 0:1], inputs["sq64.true_shape"][None, 0:1], None)
        _, r, f = model.decode(
            big.tokens, big.pos, inputs["sq224.true_shape"][None], m, render=True, return_feats=True
        )
    assert rel_err(r[:, :, ::8, ::8, :], expected["sq224.render.raw_sub8"]) < 1e-4
    for j in range(4):
        assert rel_err(f[j], expected[f"sq224.render.feats.{j}"]) < 1e-4


def test_clean_api_matches_low_level_call(model, inputs, sq64):
    X, P, T = sq64
    images = (inputs["sq64.u8"].float() / 255)[None]
    with torch.no_grad():
        enc = model.encode(images)
        memory, geo = model.update(select_views(enc, slice(0, 3)), compute_cameras=True)
        ref_mem, ref_raw, ref_feats = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3], return_feats=True)
        rendered = model.render(enc, memory)
    assert rel_err(geo.raw, ref_raw) < 1e-5
    assert geo.points.shape == (1, 3, 64, 64, 3) and geo.conf.shape == (1, 3, 64, 64)
    assert geo.enc_features.shape == (1, 3, 4, 4, 48) and geo.dec_features.shape == (1, 3, 4, 4, 32)
    assert rel_err(geo.dec_features.reshape(1, 3, 16, 32), ref_feats[-1]) < 1e-5
    assert geo.camera_poses.shape == (1, 3, 4, 4) and rendered.camera_poses is None
    assert rendered.points.shape == (1, 5, 64, 64, 3)
    assert rel_err(memory.layer(2), ref_mem.layer(2)) < 1e-5


def test_render_leaves_memory_bit_identical(model, sq64):
    X, P, T = sq64
    with torch.no_grad():
        memory, _ = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3])
        snapshot = memory.clone()
        for _ in range(2):
            model.decode(X, P, T, memory, render=True)
    assert memory.counters == snapshot.counters and memory.num_tokens == snapshot.num_tokens
    assert torch.equal(memory.labels, snapshot.labels)
    assert all(torch.equal(memory.layer(i), snapshot.layer(i)) for i in range(memory.num_layers))


def test_growing_buffers_equal_concatenation(model, sq64):
    """Nine one-view updates: buffers reallocate (capacity doubling) and equal a grad-mode (concat) run."""
    X, P, T = sq64
    order = [0, 1, 2, 3, 4, 2, 1, 0, 3]
    capacities = set()
    with torch.no_grad():
        grown = None
        for i in order:
            grown, _ = model.decode(X[:, i : i + 1], P[:, i : i + 1], T[:, i : i + 1], grown)
            capacities.add(grown.capacity)
    concat = None
    with torch.enable_grad():
        x = X.clone().requires_grad_(True)  # autograd recording -> functional (concatenating) path
        for i in order:
            concat, _ = model.decode(x[:, i : i + 1], P[:, i : i + 1], T[:, i : i + 1], concat)
    assert len(capacities) > 1 and grown.capacity >= grown.num_tokens == 9 * 16
    assert concat.capacity == concat.num_tokens == grown.num_tokens
    assert torch.equal(grown.labels, concat.labels)
    for i in range(3):
        assert torch.allclose(grown.layer(i), concat.layer(i).detach(), atol=1e-6)


def test_branching_from_an_old_memory_does_not_corrupt_the_newer_one(model, sq64):
    X, P, T = sq64
    with torch.no_grad():
        base, _ = model.decode(X[:, 0:2], P[:, 0:2], T[:, 0:2])
        newer, _ = model.decode(X[:, 2:3], P[:, 2:3], T[:, 2:3], base)
        snapshot = newer.clone()
        other, _ = model.decode(X[:, 4:5], P[:, 4:5], T[:, 4:5], base)  # same rows, other content
    assert torch.equal(newer.layer(0), snapshot.layer(0))
    assert not torch.equal(other.layer(0)[:, 32:], newer.layer(0)[:, 32:])


def test_memory_clone_remove_and_overwrite():
    memory = Memory([torch.arange(12.0).view(1, 6, 2)], torch.tensor([[0, 0, 1, 1, 2, 2]]), 6, 3, 3, 6, [6])
    copy = memory.clone()
    copy.overwrite_image_tokens(1, [torch.full((1, 2, 2), -1.0)])
    assert torch.equal(copy.layer(0)[0, 2:4], torch.full((2, 2), -1.0))
    assert memory.layer(0)[0, 2, 0] == 4.0  # the clone is independent
    smaller = memory.remove_images([0, 2])
    assert smaller.num_tokens == 2 and smaller.labels.tolist() == [[1, 1]] and smaller.counters == (3, 3, 6)
    with pytest.raises(ValueError):
        memory.overwrite_image_tokens(1, [torch.zeros(1, 3, 2)])


def test_gradients_flow_to_decoder_features(model, sq64):
    X, P, T = sq64
    x = X.clone().requires_grad_(True)
    memory, _, feats = model.decode(x[:, 0:2], P[:, 0:2], T[:, 0:2], return_feats=True)
    _, _, feats2 = model.decode(x[:, 2:4], P[:, 2:4], T[:, 2:4], memory, render=True, return_feats=True)
    (feats[-1].square().sum() + feats2[-1].square().sum()).backward()
    assert x.grad is not None and x.grad[:, 0:4].abs().sum() > 0
    assert model.decoder.blocks_dec[0].cross_attn.projk.weight.grad is not None
    model.zero_grad(set_to_none=True)


def test_bf16_autocast_runs_and_keeps_head_in_fp32():
    torch.manual_seed(0)
    model = OnlineBackbone(online_preset("tiny")).eval()
    images = torch.rand(1, 2, 3, 64, 64)
    with torch.no_grad():
        reference_memory, reference = model.update(model.encode(images))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            enc = model.encode(images)
            memory, geo = model.update(enc)
            rendered = model.render(enc, memory)
    assert geo.raw.dtype == torch.float32 and geo.points.dtype == torch.float32
    assert memory.buffers[0].dtype == torch.bfloat16
    assert torch.isfinite(rendered.points).all()
    assert rel_err(geo.raw, reference.raw) < 0.1


@pytest.mark.parametrize("name", ["tiny", "small", "base"])
def test_preset_shapes(name):
    torch.manual_seed(0)
    config = online_preset(name)
    model = OnlineBackbone(config).eval()
    size = 32 if name != "tiny" else 64
    images = torch.rand(1, 2, 3, size, size)
    with torch.no_grad():
        enc = model.encode(images)
        memory, geo = model.update(enc)
        rendered = model.render(enc, memory)
    h = size // 16
    assert enc.tokens.shape == (1, 2, h * h, config.enc_embed_dim)
    assert geo.points.shape == (1, 2, size, size, 3) and rendered.conf.shape == (1, 2, size, size)
    assert geo.dec_features.shape == (1, 2, h, h, config.dec_embed_dim)
    assert memory.num_tokens == 2 * h * h and memory.token_dim == 2 * config.dec_embed_dim
    assert (rendered.conf >= 1).all()


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("name", ["official_224", "official_512"])
def test_official_parameter_counts_on_meta_device(name):
    with torch.device("meta"):
        model = OnlineBackbone(online_preset(name))
    assert _count(model.encoder) == 303_098_880
    assert _count(model.decoder) == 120_331_264
    assert next(model.parameters()).is_meta


def test_preset_sizes():
    with torch.device("meta"):
        tiny = OnlineBackbone(online_preset("tiny"))
        small = OnlineBackbone(online_preset("small"))
        no_feedback = OnlineBackbone(online_preset("official_224", feedback="none"))
    assert _count(tiny) < 2_000_000
    assert 5_000_000 <= _count(small) <= 8_000_000
    assert _count(no_feedback.decoder) == 115_607_296


def test_config_validation_names_the_key():
    from pano3d.errors import UserError

    with pytest.raises(UserError, match="dec_num_heads"):
        online_preset("tiny", dec_num_heads=3)
    with pytest.raises(UserError, match="allowed"):
        online_preset("huge")


def test_memory_from_inference_mode_can_be_extended_outside_it():
    torch.manual_seed(0)
    model = OnlineBackbone(online_preset("tiny")).eval()
    images = torch.rand(1, 3, 3, 64, 64)
    with torch.inference_mode():
        enc = model.encode(images)
        memory, _ = model.update(select_views(enc, slice(0, 2)))
    with torch.no_grad():
        enc = model.encode(images)
        bigger, _ = model.update(select_views(enc, [2]), memory)
    assert bigger.num_tokens == 3 * 16 and bigger.counters == (3, 3, 48)
