"""Model folders: save / load round trip, backbone-only folders, shipped names, broken folders."""

from __future__ import annotations

import dataclasses
import json
import logging

import pytest
import torch
from safetensors.torch import load_file, save_file

from pano3d.errors import UserError
from pano3d.model import Pano3D, available_model_names, pano3d_preset
from pano3d.model import io as model_io


@pytest.fixture(scope="module")
def tiny_model() -> Pano3D:
    torch.manual_seed(0)
    return Pano3D(pano3d_preset("tiny_all_to_all")).eval()


IMAGES = torch.rand(1, 2, 3, 28, 28, generator=torch.Generator().manual_seed(0))


def test_round_trip_gives_bit_identical_outputs(tmp_path, tiny_model):
    tiny_model.set_class_embeddings(torch.randn(3, 32), ["wall", "floor", "chair"], text_encoder="hash:32")
    folder = tiny_model.save_pretrained(tmp_path / "model")
    header = json.loads((folder / "config.json").read_text())
    assert header["architecture"] == "pano3d" and header["config"]["head"]["class_names"][2] == "chair"
    keys = load_file(str(folder / "model.safetensors")).keys()
    assert all(k.startswith(("backbone.", "head.")) for k in keys)
    assert "head.decoder.class_head.class_embeddings" in keys
    loaded = Pano3D.from_pretrained(folder).eval()
    assert loaded.class_names == ["wall", "floor", "chair"]
    assert loaded.config == tiny_model.config
    with torch.no_grad():
        a, b = tiny_model.forward_all(IMAGES), loaded.forward_all(IMAGES)
    assert torch.equal(a.segmentation.class_logits, b.segmentation.class_logits)
    assert torch.equal(a.segmentation.mask_logits, b.segmentation.mask_logits)
    assert torch.equal(a.geometry.points, b.geometry.points)
    # freeze flags survive loading onto the meta device and assigning
    assert not any(p.requires_grad for p in loaded.backbone.encoder.parameters())
    assert all(p.requires_grad for p in loaded.head.parameters())


def test_saving_replaces_an_existing_folder_whole(tmp_path, tiny_model):
    folder = tmp_path / "model"
    tiny_model.save_pretrained(folder)
    (folder / "stale.txt").write_text("old")
    tiny_model.save_pretrained(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors"]


def test_backbone_only_folder_gives_a_fresh_head(tmp_path, tiny_model, caplog):
    folder = model_io.save_backbone_only(tiny_model, tmp_path / "pi3")
    assert json.loads((folder / "config.json").read_text())["architecture"] == "pi3"
    head = pano3d_preset("tiny_all_to_all").head
    with caplog.at_level(logging.WARNING, logger="pano3d.model.io"):
        loaded = Pano3D.from_pretrained(folder, head=head)
    assert "freshly initialised" in caplog.text
    assert loaded.config.backbone == "all_to_all"
    for (name, a), b in zip(tiny_model.backbone.state_dict().items(), loaded.backbone.state_dict().values()):
        assert torch.equal(a, b), name
    assert not torch.equal(loaded.head.decoder.query_feat.weight, tiny_model.head.decoder.query_feat.weight)


def test_missing_and_unexpected_keys_are_listed(tmp_path, tiny_model):
    folder = tiny_model.save_pretrained(tmp_path / "model")
    state = load_file(str(folder / "model.safetensors"))
    del state["head.decoder.query_embed.weight"]
    state["head.extra.weight"] = torch.zeros(1)
    save_file(state, str(folder / "model.safetensors"))
    with pytest.raises(
        UserError, match=r"missing keys: head\.decoder\.query_embed\.weight.*unexpected keys: head"
    ):
        Pano3D.from_pretrained(folder)


def test_mis_shaped_weights_are_refused(tmp_path, tiny_model):
    folder = tiny_model.save_pretrained(tmp_path / "model")
    header = json.loads((folder / "config.json").read_text())
    header["config"]["head"]["num_queries"] = 9
    (folder / "config.json").write_text(json.dumps(header))
    with pytest.raises(UserError, match="query_feat"):
        Pano3D.from_pretrained(folder)


def test_corrupt_weights_file(tmp_path, tiny_model):
    folder = tiny_model.save_pretrained(tmp_path / "model")
    (folder / "model.safetensors").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(UserError, match="cannot read weights"):
        Pano3D.from_pretrained(folder)


def test_bad_config_values_name_the_key(tmp_path, tiny_model):
    folder = tiny_model.save_pretrained(tmp_path / "model")
    header = json.loads((folder / "config.json").read_text())
    header["config"]["head"]["feature_mode"] = "E+F+D"
    (folder / "config.json").write_text(json.dumps(header))
    with pytest.raises(UserError, match=r"config\.head\.feature_mode"):
        Pano3D.from_pretrained(folder)


def test_names_resolve_to_package_folders(tmp_path, tiny_model, monkeypatch):
    monkeypatch.setattr(model_io, "weights_dir", lambda: tmp_path)
    tiny_model.save_pretrained(tmp_path / "pano3d-test-tiny")
    (tmp_path / "not-a-model").mkdir()
    assert available_model_names() == ["pano3d-test-tiny"]
    loaded = Pano3D.from_pretrained("pano3d-test-tiny")
    assert loaded.config == tiny_model.config
    with pytest.raises(UserError, match="available names: pano3d-test-tiny"):
        Pano3D.from_pretrained("pano3d-synth-huge")


def test_no_shipped_names_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(model_io, "weights_dir", lambda: tmp_path / "absent")
    with pytest.raises(UserError, match="none are installed"):
        Pano3D.from_pretrained("pano3d-synth-small")


def test_other_architectures_are_refused(tmp_path, tiny_model):
    from pano3d.backbones.io import save_backbone_folder

    folder = save_backbone_folder({"w": torch.zeros(1)}, {}, tmp_path / "vggt", architecture="vggt")
    with pytest.raises(UserError, match="'vggt' is not a Pano3D model"):
        Pano3D.from_pretrained(folder)


def test_online_round_trip_and_backbone_only_folder(tmp_path):
    torch.manual_seed(1)
    model = Pano3D(pano3d_preset("tiny")).eval()
    frames = torch.rand(1, 2, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    loaded = Pano3D.from_pretrained(model.save_pretrained(tmp_path / "online")).eval()
    with torch.no_grad():
        memory_a, a = model.update(frames)
        memory_b, b = loaded.update(frames)
        ra = model.render(frames, memory_a, a.segmentation.queries)
        rb = loaded.render(frames, memory_b, b.segmentation.queries)
    assert torch.equal(ra.segmentation.mask_logits, rb.segmentation.mask_logits)
    assert torch.equal(ra.geometry.points, rb.geometry.points)
    folder = model_io.save_backbone_only(model, tmp_path / "must3r")
    assert json.loads((folder / "config.json").read_text())["architecture"] == "must3r"
    fresh = Pano3D.from_pretrained(folder, head=model.config.head)
    assert fresh.config.backbone == "online"
    fresh_state = fresh.backbone.state_dict()
    assert all(torch.equal(v, fresh_state[k]) for k, v in model.backbone.state_dict().items())


def test_half_precision_folder_loads_as_float32(tmp_path):
    import torch

    from pano3d.model import Pano3D
    from pano3d.model.config import pano3d_preset

    torch.manual_seed(0)
    model = Pano3D(pano3d_preset("tiny")).eval()
    model.to(torch.bfloat16).save_pretrained(tmp_path / "half")
    loaded = Pano3D.from_pretrained(tmp_path / "half")
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    for a, b in zip(model.parameters(), loaded.parameters()):
        assert torch.equal(a.float(), b)


def test_bfloat16_folder_with_provenance(tmp_path, tiny_model):
    record = {"recipe": ["configs/a.yaml"], "data_seeds": {"train": "scene_seed(0, i)"}, "commit": "abc"}
    path = tiny_model.save_pretrained(tmp_path / "m", dtype=torch.bfloat16, provenance=record)
    stored = load_file(str(path / "model.safetensors"))
    floats = [t for t in stored.values() if t.is_floating_point()]
    assert floats and all(t.dtype == torch.bfloat16 for t in floats)
    assert model_io.read_provenance(path) == record
    loaded = Pano3D.from_pretrained(path)
    for name, value in tiny_model.state_dict().items():
        got = loaded.state_dict()[name]
        assert got.dtype == value.dtype  # computed in float32
        if value.is_floating_point():
            torch.testing.assert_close(got, value.to(torch.bfloat16).float(), rtol=0, atol=0)
    assert model_io.read_provenance(tiny_model.save_pretrained(tmp_path / "plain")) == {}


def test_loading_a_small_model_draws_no_random_numbers(tmp_path, tiny_model):
    folder = tiny_model.save_pretrained(tmp_path / "model")
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    loaded = Pano3D.from_pretrained(folder)  # built on the CPU (< META_BUILD_MIN_PARAMS), RNG restored
    assert torch.equal(torch.rand(3), expected)
    for a, b in zip(tiny_model.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)


def test_round_trip_with_the_small_model_options(tmp_path):
    """The optional pixel stem and dense read-outs load back whole (no tensor left on the meta
    device) and give bit-identical outputs."""
    torch.manual_seed(0)
    config = pano3d_preset("tiny_all_to_all")
    head = dataclasses.replace(config.head, stem_channels=8, dense_aux=True)
    config = dataclasses.replace(config, head=head)
    model = Pano3D(config).eval()
    loaded = Pano3D.from_pretrained(model.save_pretrained(tmp_path / "model")).eval()
    with torch.no_grad():
        a, b = model.forward_all(IMAGES), loaded.forward_all(IMAGES)
    assert torch.equal(a.segmentation.mask_logits, b.segmentation.mask_logits)
