"""`pano3d convert panst3r`: the fixture checkpoint converts, every key mapped, bad input refused."""

from __future__ import annotations

import argparse
import json

import pytest
import torch
from safetensors.torch import save_file

from pano3d.cli.main import main
from pano3d.convert.panst3r import decoder_config_from_constructor, parse_nested_constructor
from pano3d.convert.safe_load import load_checkpoint
from pano3d.errors import UserError
from pano3d.model.io import read_provenance
from pano3d.panst3r.io import load_panst3r
from support.panst3r_support import (
    CLASSES,
    FIXTURE,
    convert_fixture,
    dinov2_config_folder,
    rel_err,
    scene,
    scene_images,
)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    pytest.importorskip("transformers")
    pytest.importorskip("sentencepiece")
    return convert_fixture(tmp_path_factory.mktemp("panst3r"))


def test_converted_folder_reproduces_the_official_outputs(converted):
    model = load_panst3r(converted)
    assert model.config.class_names == CLASSES
    assert model.config.postprocess == "standard_v1"  # the checkpoint's postprocess_default
    # class embeddings computed by the text tower equal the official TextEncoder output
    assert rel_err(model.class_embeddings, scene("land6")["trace"]["TextEncoder/0/out"]) < 1e-5
    out = model.predict(scene_images("land6"), num_keyframes=4)
    ref = scene("land6")["outputs"]
    assert rel_err(out.pred_logits, ref["pred_logits"][0]) < 1e-4
    for i in range(6):
        assert rel_err(out.pred_masks[i], ref[f"pred_masks/{i}"][0]) < 1e-4


def test_provenance_states_the_licence(converted):
    provenance = read_provenance(converted)
    assert "non-commercial" in provenance["licence"]
    assert provenance["epoch"] == 0
    header = json.loads((converted / "config.json").read_text())
    assert header["architecture"] == "panst3r"


def _save(tmp_path, weights, name="ckpt.pth", **args_update):
    checkpoint = load_checkpoint(FIXTURE / "checkpoint.pth")
    args = argparse.Namespace(**{**vars(checkpoint["args"]), **args_update})
    path = tmp_path / name
    torch.save({"args": args, "weights": weights, "epoch": 0}, path)
    return path


def _convert(tmp_path, checkpoint, *extra):
    return main(["convert", "panst3r", str(checkpoint), str(tmp_path / "out"), *extra])


def test_transformers5_attention_keys_are_accepted(tmp_path):
    weights = load_checkpoint(FIXTURE / "checkpoint.pth")["weights"]
    renamed = {
        k.replace("attention.attention.query.", "attention.q_proj.")
        .replace("attention.attention.key.", "attention.k_proj.")
        .replace("attention.attention.value.", "attention.v_proj.")
        .replace("attention.output.dense.", "attention.o_proj."): v
        for k, v in weights.items()
    }
    assert renamed.keys() != weights.keys()
    checkpoint = _save(tmp_path, renamed)
    assert _convert(tmp_path, checkpoint, "--dinov2", str(dinov2_config_folder(tmp_path))) == 0
    model = load_panst3r(tmp_path / "out")
    state = model.state_dict()
    for key, value in weights.items():
        mapped = key.replace("must3r_encoder.", "backbone.encoder.").replace(
            "must3r_decoder.", "backbone.decoder."
        )
        assert torch.equal(state[mapped], value)
    assert model.class_embeddings.shape == (0, 768)


def test_dinov2_weights_from_the_hf_folder(tmp_path):
    weights = load_checkpoint(FIXTURE / "checkpoint.pth")["weights"]
    dino = {
        k.removeprefix("dino_encoder.dinov2."): v for k, v in weights.items() if k.startswith("dino_encoder.")
    }
    rest = {k: v for k, v in weights.items() if not k.startswith("dino_encoder.")}
    checkpoint = _save(tmp_path, rest)
    folder = dinov2_config_folder(tmp_path)
    assert _convert(tmp_path, checkpoint, "--dinov2", str(folder)) == 2  # no weights anywhere
    save_file({k: v.contiguous() for k, v in dino.items()}, str(folder / "model.safetensors"))
    assert _convert(tmp_path, checkpoint, "--dinov2", str(folder)) == 0
    state = load_panst3r(tmp_path / "out").state_dict()
    assert all(torch.equal(state[f"dino_encoder.dinov2.{k}"], v) for k, v in dino.items())


@pytest.mark.parametrize("change", ["missing", "unexpected", "shape"])
def test_key_mismatches_are_refused_by_name(tmp_path, capsys, change):
    weights = dict(load_checkpoint(FIXTURE / "checkpoint.pth")["weights"])
    key = "panoptic_decoder.mask_transformer.lang_embed.bias"
    if change == "missing":
        del weights[key]
    elif change == "unexpected":
        weights["panoptic_decoder.nocls_token"] = torch.zeros(768)
        key = "panoptic_decoder.nocls_token"
    else:
        weights[key] = torch.zeros(3)
    checkpoint = _save(tmp_path, weights)
    assert _convert(tmp_path, checkpoint, "--dinov2", str(dinov2_config_folder(tmp_path))) == 2
    err = capsys.readouterr().err
    assert key in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    weights = load_checkpoint(FIXTURE / "checkpoint.pth")["weights"]
    folder = str(dinov2_config_folder(tmp_path))
    softmax = _save(
        tmp_path, weights, "softmax.pth", panoptic_decoder="PanopticDecoder(label_mode='softmax')"
    )
    cases = [
        ([str(softmax), "--dinov2", folder], "label_mode"),
        ([str(FIXTURE / "checkpoint.pth")], "dinov2-large (no --dinov2 given)"),
        ([str(FIXTURE / "checkpoint.pth"), "--classes", "scannet20"], "--classes needs --text-encoder"),
        ([str(tmp_path / "none.pth")], "checkpoint not found"),
        ([str(FIXTURE / "checkpoint.pth"), "--dinov2", str(tmp_path)], "cannot read the DINOv2 config"),
    ]
    for extra, message in cases:
        assert _convert(tmp_path, *extra) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (extra, err)
    assert main(["convert", "must3r", str(softmax), str(tmp_path / "o"), "--dinov2", folder]) == 2
    assert "apply to 'panst3r' only" in capsys.readouterr().err


def test_pickled_code_is_not_executed(tmp_path, capsys):
    class Payload:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pth"
    torch.save({"args": Payload(), "weights": {}, "epoch": 0}, path)
    assert _convert(tmp_path, path) == 2
    captured = capsys.readouterr()
    assert "pwned" not in captured.out and "refusing to load" in captured.err


def test_nested_constructor_strings_are_parsed_not_evaluated():
    name, kwargs = parse_nested_constructor(
        "PanopticDecoder(input_mixer=InputMixer(img_size=[512, 512], patch_size=16, in_dim=2816, "
        "hidden_dim=768), upscaler=LoftUpUpscaler(input_dim=768, dim=384, output_stride=2, "
        "patch_size=16), mask_dim=384)",
        {"PanopticDecoder", "InputMixer", "LoftUpUpscaler"},
        "test",
    )
    assert name == "PanopticDecoder" and kwargs["upscaler"][0] == "LoftUpUpscaler"
    cfg = decoder_config_from_constructor(
        "PanopticDecoder(input_mixer=InputMixer(img_size=[512, 512], patch_size=16, in_dim=2816, "
        "hidden_dim=768, num_heads=12, num_layers=3, ff_dim_mult=4), "
        "upscaler=LoftUpUpscaler(input_dim=768, dim=384, output_stride=2, patch_size=16), "
        "mask_dim=384, label_mode='sigmoid', text_encoder='siglip')"
    )
    assert cfg.upscaler.kind == "loftup" and cfg.mask_dim == 384 and cfg.input_mixer.num_layers == 3
    with pytest.raises(UserError, match="not supported"):
        parse_nested_constructor("PanopticDecoder(upscaler=__import__('os'))", {"PanopticDecoder"}, "t")
    with pytest.raises(UserError, match="class 'Evil'"):
        parse_nested_constructor("PanopticDecoder(upscaler=Evil())", {"PanopticDecoder"}, "t")
