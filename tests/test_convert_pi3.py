"""Conversion of official Pi3 checkpoints into pano3d model folders, and loading them back."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
import torch
from safetensors.torch import load_file, save_file

from pano3d.backbones.all_to_all import PRESETS, all_to_all_preset, load_all_to_all_backbone
from pano3d.backbones.all_to_all.loading import expected_shapes
from pano3d.backbones.io import save_backbone_folder
from pano3d.config import to_dict
from pano3d.convert.pi3 import convert_pi3, infer_pi3_config
from pano3d.errors import UserError
from test_backbone_all_to_all import FIXTURE_TOLERANCE, OUTPUT_KEYS, fixture_config, relative_error


@pytest.fixture
def fixture_weights(fixtures_dir):
    return fixtures_dir / "pi3" / "model.safetensors"


def write_checkpoint(folder, state, hf_config: dict | None = None):
    folder.mkdir(parents=True, exist_ok=True)
    save_file(state, str(folder / "model.safetensors"))
    if hf_config is not None:
        (folder / "config.json").write_text(json.dumps(hf_config))
    return folder / "model.safetensors"


def test_convert_fixture_writes_folder_and_round_trips(fixture_weights, fixtures_dir, tmp_path):
    out = tmp_path / "pi3_tiny"
    convert_pi3(fixture_weights, out)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors"]
    header = json.loads((out / "config.json").read_text())
    assert header == {
        "format": "pano3d-model",
        "version": 1,
        "architecture": "pi3",
        "config": to_dict(fixture_config(fixtures_dir)),
    }
    source, written = load_file(fixture_weights), load_file(out / "model.safetensors")
    assert written.keys() == source.keys()
    assert all(torch.equal(written[k], source[k]) for k in source)

    model = load_all_to_all_backbone(out)
    assert not model.training
    golden_in = load_file(fixtures_dir / "pi3" / "inputs.safetensors")
    golden_out = load_file(fixtures_dir / "pi3" / "outputs.safetensors")
    with torch.no_grad():
        result = model(golden_in["imgs"])
    for key in ("points", *OUTPUT_KEYS):
        assert relative_error(result.raw[key], golden_out[f"orig.{key}"]) <= FIXTURE_TOLERANCE, key


def test_convert_accepts_folder_and_reads_rope_base_from_hf_config(fixture_weights, tmp_path):
    state = load_file(fixture_weights)
    src = write_checkpoint(tmp_path / "hf", state, {"pos_type": "rope50", "decoder_size": "large"}).parent
    convert_pi3(src, tmp_path / "out")
    config = json.loads((tmp_path / "out" / "config.json").read_text())["config"]
    assert config["rope_base"] == 50.0
    bad = write_checkpoint(tmp_path / "bad", state, {"pos_type": "sincos"})
    with pytest.raises(UserError, match="pos_type 'sincos' is not supported"):
        convert_pi3(bad, tmp_path / "out2")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.update({"extra_head.weight": torch.zeros(2)}), "unexpected keys: extra_head.weight"),
        (lambda s: s.pop("conf_head.proj.bias"), "missing keys: conf_head.proj.bias"),
        (
            lambda s: s.update({"camera_head.fc_t.bias": torch.zeros(4)}),
            r"camera_head.fc_t.bias \(4,\) vs \(3,\)",
        ),
        (lambda s: s.pop("register_token"), "is not a Pi3 checkpoint: missing keys register_token"),
    ],
)
def test_convert_rejects_mismatched_checkpoints(fixture_weights, tmp_path, edit, message):
    state = load_file(fixture_weights)
    edit(state)
    src = write_checkpoint(tmp_path / "src", state)
    out = tmp_path / "out"
    with pytest.raises(UserError, match=message):
        convert_pi3(src, out)
    assert not out.exists()


def test_convert_refuses_pickles_and_missing_files(tmp_path):
    pickle_path = tmp_path / "model.pth"
    pickle_path.write_bytes(b"not opened")
    with pytest.raises(UserError, match="only .safetensors"):
        convert_pi3(pickle_path, tmp_path / "out")
    with pytest.raises(UserError, match="Pi3 checkpoint not found"):
        convert_pi3(tmp_path / "absent.safetensors", tmp_path / "out")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 16)
    with pytest.raises(UserError, match="cannot read"):
        convert_pi3(garbage, tmp_path / "out")


@pytest.mark.parametrize("name", list(PRESETS))
def test_shape_inference_recovers_every_preset(name):
    config = all_to_all_preset(name)
    meta_state = {k: torch.empty(shape, device="meta") for k, shape in expected_shapes(config).items()}
    assert infer_pi3_config(meta_state) == config


def test_converting_again_replaces_the_folder(fixture_weights, tmp_path):
    out = tmp_path / "out"
    convert_pi3(fixture_weights, out)
    (out / "stale.txt").write_text("old")
    convert_pi3(fixture_weights, out)
    assert not (out / "stale.txt").exists()
    # a folder that is not a model folder is not replaced (its files would be deleted)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(UserError, match="not a model folder"):
        convert_pi3(fixture_weights, tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_loader_rejects_other_architectures_and_bad_configs(fixture_weights, fixtures_dir, tmp_path):
    state = load_file(fixture_weights)
    save_backbone_folder(state, fixture_config(fixtures_dir), tmp_path / "other", "must3r")
    with pytest.raises(UserError, match="holds a 'must3r' backbone"):
        load_all_to_all_backbone(tmp_path / "other")
    save_backbone_folder(state, {"enc_depth": "two"}, tmp_path / "bad_config", "pi3")
    with pytest.raises(UserError, match="enc_depth"):
        load_all_to_all_backbone(tmp_path / "bad_config")
    shutil.copytree(tmp_path / "bad_config", tmp_path / "wrong_sizes")
    header = json.loads((tmp_path / "wrong_sizes" / "config.json").read_text())
    header["config"] = to_dict(dataclasses.replace(fixture_config(fixtures_dir), point_out_dim=16))
    (tmp_path / "wrong_sizes" / "config.json").write_text(json.dumps(header))
    with pytest.raises(UserError, match="weight shapes do not match"):
        load_all_to_all_backbone(tmp_path / "wrong_sizes")
