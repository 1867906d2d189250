"""PanSt3R model: parity with the official code on the fixtures, parameter counts, portrait modes."""

from __future__ import annotations

import functools

import pytest
import torch

from pano3d.panst3r.config import panst3r_preset
from pano3d.panst3r.model import PanSt3R
from support.panst3r_support import CALL_VIEWS, SCENES, fixture_model, rel_err, scene, scene_images

TOL = 1e-4


@functools.cache
def _run(name: str, portrait: str = "official"):
    trace: dict = {}
    out = fixture_model(portrait).predict(scene_images(name), num_keyframes=4, trace=trace)
    return out, trace


@pytest.mark.parametrize("name", SCENES)
def test_outputs_match_official(name):
    out, _ = _run(name)
    ref = scene(name)["outputs"]
    assert out.keyframes == [0, 1, 3, 5]
    assert rel_err(out.pred_logits, ref["pred_logits"][0]) < TOL
    assert rel_err(out.out_queries, ref["out_queries"][:, 0]) < TOL
    shapes = scene(name)["inputs"]["true_shape"]
    for i, (H, W) in enumerate(shapes.tolist()):
        official = ref[f"pointmaps/{i}"][0]
        # quirk: official pointmaps of portrait views come back transposed (W, H, 7)
        assert out.raw[i].shape == (H, W, 7)
        raw = out.raw[i].transpose(0, 1) if H > W else out.raw[i]
        assert rel_err(raw, official) < TOL
        assert rel_err(out.pred_masks[i], ref[f"pred_masks/{i}"][0]) < TOL


@pytest.mark.parametrize("name", SCENES)
def test_untraced_run_equals_the_traced_one(name):
    """Without a trace, the views that only get the prediction heads skip their mask-transformer
    memory (`with_memory=False`): same outputs, bit for bit."""
    traced, _ = _run(name)
    plain = fixture_model().predict(scene_images(name), num_keyframes=4)
    assert torch.equal(plain.pred_logits, traced.pred_logits)
    for a, b, c, d in zip(plain.pred_masks, traced.pred_masks, plain.raw, traced.raw):
        assert torch.equal(a, b) and torch.equal(c, d)


@pytest.mark.parametrize("name", SCENES)
def test_intermediates_match_official(name):
    _, trace = _run(name)
    ref = scene(name)["trace"]
    for k, view in enumerate(CALL_VIEWS[name]):
        assert rel_err(trace[f"enc/{view}"], ref[f"PanSt3R.forward_must3r_encoder/0/out/0/{view}"]) < TOL
        assert rel_err(trace[f"dino/{view}"], ref[f"PanSt3R.forward_dino/{k}/out"][0, 0]) < TOL
        y = ref[f"panst3r.engine.must3r.inference_decoder_render/{k}/out/y_must3r"][0, 0]
        assert rel_err(trace[f"dec/{view}"], y) < TOL
        wrapper = f"PanopticDecoder._upscaler_wrapper/{k}/out"
        assert rel_err(trace[f"memory/{view}"], ref[f"{wrapper}/0/0"][0]) < TOL
        assert rel_err(trace[f"mask_features/{view}"], ref[f"{wrapper}/1"][0]) < TOL
    for layer, logits in enumerate(trace["aux_logits"]):
        official = ref[f"MaskTransformer.forward_prediction_heads/{layer}/out/outputs_class"][0]
        assert rel_err(logits, official) < TOL


@pytest.mark.parametrize("name", SCENES)
def test_memory_matches_official(name):
    out, _ = _run(name)
    ref = scene(name)["trace"]
    memory = out.memory
    assert torch.equal(memory.labels, ref["must3r.engine.inference.inference_multi_ar/0/out/mem/1"])
    # official memory mode norm_y stores norm_y(tokens); the converted folder caches keys / values
    # (kv, same outputs): compare through the block's projection
    for layer in range(memory.num_layers):
        block = fixture_model().backbone.decoder.blocks_dec[layer]
        official = ref[f"must3r.engine.inference.inference_multi_ar/0/out/mem/0/{layer}"]
        keys, values = block.memory_keys_values(memory.layer(layer))
        want_k, want_v = block.cross_attn.prepare_kv(official)
        assert rel_err(keys, want_k) < TOL and rel_err(values, want_v) < TOL


def test_native_portrait_mode():
    """native mode: landscape views unchanged; a portrait view gets native-layout masks and
    DINOv2 tokens in MUSt3R's order."""
    official, trace_o = _run("mixed6")
    native, trace_n = _run("mixed6", "native")
    assert official.masks_transposed == [False, False, False, True, False, False]
    assert native.masks_transposed == [False] * 6
    assert native.pred_masks[3].shape == (16, 48, 32)
    assert official.native_masks()[3].shape == (16, 48, 32)
    dino_o = trace_o["dino/3"].reshape(4, 6, -1)  # official: transposed (landscape) grid
    assert torch.allclose(trace_n["dino/3"].reshape(6, 4, -1), dino_o.transpose(0, 1))
    land_o, _ = _run("land6")
    land_n, _ = _run("land6", "native")
    assert torch.allclose(land_o.pred_logits, land_n.pred_logits)
    for a, b in zip(land_o.pred_masks, land_n.pred_masks):
        assert torch.equal(a, b)


@pytest.mark.parametrize(
    "version, total, decoder", [("v1", 878_891_009, 151_092_225), ("v2", 805_574_387, 77_775_603)]
)
def test_official_parameter_counts(version, total, decoder):
    with torch.device("meta"):
        model = PanSt3R(panst3r_preset(version))

    def count(module):
        return sum(p.numel() for p in module.parameters())

    assert count(model) == total
    assert count(model.panoptic_decoder) == decoder
    assert count(model.dino_encoder) == 304_368_640
    assert count(model.backbone) == 303_098_880 + 120_331_264
    # official key count (1170 / 1244) plus the stored class embeddings
    assert len(model.state_dict()) == {"v1": 1170, "v2": 1244}[version] + 1


def test_loftup_shapes_portrait_native():
    """v2 (no fixture): LoftUp mask features come back in the native layout for a portrait view."""
    from pano3d.panst3r.loftup import LoftUpUpscaler

    torch.manual_seed(0)
    up = LoftUpUpscaler(input_dim=24, dim=16, n_freqs=4, num_heads=2).eval()
    tokens = torch.randn(1, 6 * 4, 24)
    memory, masks = up(tokens, torch.rand(1, 3, 96, 64) * 2 - 1, (6, 4))
    assert memory.shape == (1, 24, 6, 4) and masks.shape == (1, 16, 48, 32)
    assert torch.isfinite(masks).all()


def test_tiny_v2_folder_round_trip_and_portrait_layout(tmp_path):
    """A v2-style model (input mixer + LoftUp) saves, reloads and predicts; LoftUp portrait masks
    are native in both portrait modes."""
    from pano3d.backbones.io import save_backbone_folder
    from pano3d.backbones.online.config import online_preset
    from pano3d.panst3r.config import (
        Dinov2Config,
        InputMixerConfig,
        PanopticDecoderConfig,
        PanSt3RConfig,
        UpscalerConfig,
    )
    from pano3d.panst3r.io import load_panst3r
    from pano3d.panst3r.model import ARCHITECTURE

    decoder = PanopticDecoderConfig(
        input_mixer=InputMixerConfig(32, 2, 1, 2), upscaler=UpscalerConfig(kind="loftup", dim=16, n_freqs=4),
        hidden_dim=32, mask_dim=16, ff_dim=64, num_queries=8, num_heads=4, dec_layers=2,
    )  # fmt: skip
    config = PanSt3RConfig(online_preset("tiny"), Dinov2Config(32, 2, 2), decoder, ["a", "b"], "official")
    torch.manual_seed(0)
    model = PanSt3R(config).eval()
    model.class_embeddings.copy_(torch.nn.functional.normalize(torch.randn(2, 768), dim=-1))
    save_backbone_folder(model, config, tmp_path / "m", ARCHITECTURE)
    again = load_panst3r(tmp_path / "m")
    images = [torch.rand(3, 64, 96) * 2 - 1, torch.rand(3, 96, 64) * 2 - 1, torch.rand(3, 64, 96) * 2 - 1]
    first, second = model.predict(images, 2), again.predict(images, 2)
    assert torch.equal(first.pred_logits, second.pred_logits)
    assert [tuple(m.shape) for m in first.pred_masks] == [(8, 32, 48), (8, 48, 32), (8, 32, 48)]
    assert first.masks_transposed == [False, False, False]
