"""`pano3d convert must3r`: safe loading, constructor parsing, validation and fixture parity."""

from __future__ import annotations

import argparse
import pathlib
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from pano3d.backbones.online import load_online_backbone
from pano3d.cli.main import main
from pano3d.convert.must3r import config_from_constructors, convert_checkpoint, convert_must3r
from pano3d.convert.safe_load import load_checkpoint, parse_constructor
from pano3d.errors import UserError
from test_backbone_online import rel_err

FIXTURES = Path(__file__).parent / "fixtures" / "must3r"


class _TouchOnUnpickle:
    """A pickle payload: unpickling it would create `target`."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (pathlib.Path.touch, (self.target,))


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("convert") / "must3r_tiny"
    assert main(["convert", "must3r", str(FIXTURES / "checkpoint.pth"), str(out)]) == 0
    return out


def test_cli_conversion_reproduces_the_official_outputs(converted):
    model = load_online_backbone(converted).eval()
    assert model.config.preset == "converted" and model.config.memory_mode == "kv"
    assert model.config.enc_embed_dim == 48 and model.config.dec_depth == 3
    inputs = load_file(FIXTURES / "inputs.safetensors")
    expected = load_file(FIXTURES / "decoder_sequence_kv_fb.safetensors")
    with torch.no_grad():
        enc = model.encode_normalized(inputs["sq64.img"][None])
        X, P, T = enc.tokens, enc.pos, inputs["sq64.true_shape"][None]
        mem1, raw1 = model.decode(X[:, 0:3], P[:, 0:3], T[:, 0:3])
        mem2, raw2 = model.decode(X[:, 3:4], P[:, 3:4], T[:, 3:4], mem1)
        _, raw3 = model.decode(X[:, 3:5], P[:, 3:5], T[:, 3:5], mem2, render=True)
    assert rel_err(raw1, expected["call1.raw"]) < 1e-4
    assert rel_err(raw2, expected["call2.raw"]) < 1e-4
    assert rel_err(raw3, expected["call3.raw"]) < 1e-4
    assert rel_err(mem2.layer(1), expected["call2.mem.1"]) < 1e-4


def test_weights_equal_the_fixture_safetensors(converted):
    state = load_file(converted / "model.safetensors")
    encoder = load_file(FIXTURES / "encoder.safetensors")
    decoder = load_file(FIXTURES / "decoder.safetensors")
    assert len(state) == len(encoder) + len(decoder) == 28 + 85
    assert all(torch.equal(state[f"encoder.{k}"], v) for k, v in encoder.items())
    assert all(torch.equal(state[f"decoder.{k}"], v) for k, v in decoder.items())


def test_memory_mode_override(tmp_path):
    convert_must3r(FIXTURES / "checkpoint.pth", tmp_path / "m", memory_mode="norm_y")
    assert load_online_backbone(tmp_path / "m").config.memory_mode == "norm_y"


def test_malicious_pickle_is_refused_without_running(tmp_path, capsys):
    target = tmp_path / "pwned"
    checkpoint = tmp_path / "evil.pth"
    torch.save({"encoder": {}, "decoder": {}, "args": _TouchOnUnpickle(target)}, checkpoint)
    with pytest.raises(UserError, match="refusing to load"):
        load_checkpoint(checkpoint)
    assert main(["convert", "must3r", str(checkpoint), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "refusing to load" in err and err.count("\n") == 1
    assert not target.exists() and not (tmp_path / "out").exists()


def test_constructor_strings_are_parsed_not_evaluated(tmp_path):
    name, kwargs = parse_constructor(
        "Dust3rEncoder(img_size=(224, 224), depth=2, pos_embed='RoPE100')", {"Dust3rEncoder"}, "x"
    )
    assert name == "Dust3rEncoder" and kwargs == {"img_size": (224, 224), "depth": 2, "pos_embed": "RoPE100"}
    marker = tmp_path / "ran"
    for text, message in [
        (f"Dust3rEncoder(depth=__import__('pathlib').Path('{marker}').touch())", "not a literal"),
        ("os.system('true')", "expected 'ClassName"),
        ("Evil(depth=2)", "not supported"),
        ("Dust3rEncoder(2)", "positional"),
        ("Dust3rEncoder(**cfg)", r"'\*\*'"),
        ("Dust3rEncoder(depth=2", "cannot parse"),
    ]:
        with pytest.raises(UserError, match=message):
            parse_constructor(text, {"Dust3rEncoder"}, "x")
    assert not marker.exists()


def test_official_defaults_and_activation_constant():
    config = config_from_constructors(
        "Dust3rEncoder(img_size=(512, 512), patch_embed='ManyAR_PatchEmbed')",
        "MUSt3R(img_size=(512, 512), feedback_type='single_mlp', memory_mode='kv', "
        "pointmaps_activation=ActivationType.LINEAR)",
    )
    assert (config.enc_embed_dim, config.enc_depth, config.dec_embed_dim, config.dec_depth) == (
        1024,
        24,
        768,
        12,
    )
    assert config.img_size == 512 and config.pointmap_activation == "linear"
    plain = config_from_constructors("Dust3rEncoder()", "MUSt3R()")
    assert plain.feedback == "none" and plain.memory_mode == "norm_y"  # the official class defaults
    with pytest.raises(UserError, match="rope_f0"):  # RoPE frequency scaling: refused until supported
        config_from_constructors(
            "Dust3rEncoder(pos_embed='RoPE100_224:512')", "MUSt3R(pos_embed='RoPE100_224:512')"
        )


@pytest.mark.parametrize(
    ("encoder", "decoder", "message"),
    [
        ("Dust3rEncoder(norm_layer=1)", "MUSt3R()", "unsupported constructor arguments norm_layer"),
        ("Dust3rEncoder()", "MUSt3R(head='DPT')", "head 'DPT'"),
        ("Dust3rEncoder()", "MUSt3R(feedback_type='deep')", "feedback_type"),
        ("Dust3rEncoder()", "MUSt3R(enc_embed_dim=768)", "differs from encoder"),
        ("Dust3rEncoder()", "MUSt3R(output_dim=1024)", "output_dim"),
        ("Dust3rEncoder(pos_embed='cosine')", "MUSt3R(pos_embed='cosine')", "pos_embed"),
    ],
)
def test_unsupported_constructor_arguments(encoder, decoder, message):
    with pytest.raises(UserError, match=message):
        config_from_constructors(encoder, decoder)


def _tiny_checkpoint():
    checkpoint = load_checkpoint(FIXTURES / "checkpoint.pth")
    return {**checkpoint, "encoder": dict(checkpoint["encoder"]), "decoder": dict(checkpoint["decoder"])}


def test_key_and_shape_mismatches_are_listed():
    checkpoint = _tiny_checkpoint()
    del checkpoint["decoder"]["norm_dec.bias"]
    checkpoint["encoder"]["extra.weight"] = torch.zeros(1)
    with pytest.raises(
        UserError, match=r"missing keys: decoder\.norm_dec\.bias; unexpected keys: encoder\.extra"
    ):
        convert_checkpoint(checkpoint)
    checkpoint = _tiny_checkpoint()
    checkpoint["decoder"]["image2_embed"] = torch.zeros(1, 1, 31)
    with pytest.raises(UserError, match=r"decoder\.image2_embed \(1, 1, 31\) \(expected \(1, 1, 32\)\)"):
        convert_checkpoint(checkpoint)
    with pytest.raises(UserError, match="expected keys 'encoder', 'decoder', 'args'"):
        convert_checkpoint({"model": {}})
    with pytest.raises(UserError, match="no 'decoder' constructor"):
        convert_checkpoint({**_tiny_checkpoint(), "args": argparse.Namespace(encoder="Dust3rEncoder()")})


def test_cli_errors(tmp_path, capsys):
    assert main(["convert", "must3r", str(tmp_path / "missing.pth"), str(tmp_path / "o")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    assert main(["convert", "must3r", str(tmp_path / "junk.pth"), str(tmp_path / "o")]) == 2
    assert (
        main(["convert", "pi3", str(tmp_path / "junk.pth"), str(tmp_path / "o"), "--memory-mode", "kv"]) == 2
    )
    assert "--memory-mode applies to 'must3r' only" in capsys.readouterr().err


@pytest.mark.parametrize("seed", [0, 2, 20, 195])  # UnpicklingError, IndexError, KeyError, UnicodeDecodeError
def test_damaged_checkpoint_bytes_are_a_clear_error(tmp_path, seed):
    import random
    import warnings

    checkpoint = tmp_path / "damaged.pth"
    checkpoint.write_bytes(random.Random(seed).randbytes(2048))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and no warning leaks out of the loader
        with pytest.raises(UserError, match="damaged.pth"):
            load_checkpoint(checkpoint)
