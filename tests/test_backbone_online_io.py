"""Model folders (config.json + model.safetensors) for backbones, and loading the online backbone."""

from __future__ import annotations

import json

import pytest
import torch

from pano3d.backbones.io import (
    load_backbone_folder,
    load_state_strict,
    read_backbone_config,
    save_backbone_folder,
)
from pano3d.backbones.online import OnlineBackbone, load_online_backbone, online_preset, save_online_backbone
from pano3d.config import to_dict
from pano3d.errors import UserError


def test_save_load_roundtrip_of_the_online_backbone(tmp_path):
    torch.manual_seed(0)
    model = OnlineBackbone(online_preset("tiny")).eval()
    folder = save_online_backbone(model, tmp_path / "model")
    header = json.loads((folder / "config.json").read_text())
    assert header == {
        "format": "pano3d-model",
        "version": 1,
        "architecture": "must3r",
        "config": to_dict(model.config),
    }
    loaded = load_online_backbone(folder).eval()
    assert loaded.config == model.config
    for (name, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    assert all(p.requires_grad for p in loaded.parameters())
    images = torch.rand(1, 2, 3, 64, 64)
    with torch.no_grad():
        _, ours = model.update(model.encode(images))
        _, theirs = loaded.update(loaded.encode(images))
    assert torch.equal(ours.raw, theirs.raw)


def test_generic_folder_roundtrip_and_overwrite(tmp_path):
    state = {"a": torch.arange(4.0), "b": torch.ones(2, 2, dtype=torch.float16)}
    state["c"] = state["a"]  # shared storage is saved as two tensors
    save_backbone_folder(state, {"x": 1}, tmp_path / "m", "pi3")
    save_backbone_folder({"a": torch.zeros(1)}, {"x": 2}, tmp_path / "m", "pi3")  # atomic replace
    arch, config, loaded = load_backbone_folder(tmp_path / "m")
    assert (arch, config, list(loaded)) == ("pi3", {"x": 2}, ["a"])
    assert sorted(p.name for p in (tmp_path).iterdir()) == ["m"]  # no temporary leftovers
    save_backbone_folder(state, {"x": 1}, tmp_path / "n", "pi3")
    _, _, loaded = load_backbone_folder(tmp_path / "n")
    assert loaded["b"].dtype == torch.float16 and torch.equal(loaded["c"], state["a"])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no config.json"),
        ("{not json", "cannot read"),
        ('{"format": "other"}', "'format' must be"),
        ('{"format": "pano3d-model", "version": 7, "architecture": "must3r", "config": {}}', "version 7"),
        ('{"format": "pano3d-model", "version": 1, "architecture": "", "config": {}}', "architecture"),
        ('{"format": "pano3d-model", "version": 1, "architecture": "must3r", "config": []}', "'config'"),
    ],
)
def test_bad_folders_raise_user_errors(tmp_path, content, message):
    folder = tmp_path / "m"
    folder.mkdir()
    if content is not None:
        (folder / "config.json").write_text(content)
    with pytest.raises(UserError, match=message):
        read_backbone_config(folder)


def test_missing_weights_wrong_architecture_and_bad_keys(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_backbone_folder(tmp_path / "absent")
    save_backbone_folder({"w": torch.zeros(2)}, {}, tmp_path / "m", "pi3")
    with pytest.raises(UserError, match="'pi3' backbone"):
        load_online_backbone(tmp_path / "m")
    (tmp_path / "m" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(UserError, match="cannot read weights"):
        load_backbone_folder(tmp_path / "m")
    (tmp_path / "m" / "model.safetensors").unlink()
    with pytest.raises(UserError, match="no model.safetensors"):
        load_backbone_folder(tmp_path / "m")
    module = torch.nn.Linear(2, 3)
    with pytest.raises(UserError, match="missing keys: bias; unexpected keys: extra"):
        load_state_strict(module, {"weight": torch.zeros(3, 2), "extra": torch.zeros(1)}, "here")
    with pytest.raises(UserError, match=r"weight \(2, 2\) vs \(3, 2\)"):
        load_state_strict(module, {"weight": torch.zeros(2, 2), "bias": torch.zeros(3)}, "here")


def test_online_config_errors_name_the_key(tmp_path):
    model = OnlineBackbone(online_preset("tiny"))
    save_backbone_folder(model, {**to_dict(model.config), "depth_typo": 3}, tmp_path / "m", "must3r")
    with pytest.raises(UserError, match="depth_typo"):
        load_online_backbone(tmp_path / "m")
