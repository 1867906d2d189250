"""Mask2Former initialisation: restricted unpickling and key mapping from the detectron2 layout."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from pano3d.errors import UserError
from pano3d.heads import MaskDecoder, TextClassHead
from pano3d.model.mask2former_init import (
    PREDICTOR_PREFIX,
    init_mask_decoder_from_mask2former,
    load_detectron2_pickle,
)

D = 16


def decoder(num_layers: int = 2, num_queries: int = 4) -> MaskDecoder:
    return MaskDecoder(D, 16, 2, 32, num_layers, num_queries, TextClassHead(D, 8, 3))


def detectron2_weights(num_layers: int = 3, num_queries: int = 4, seed: int = 0) -> dict[str, np.ndarray]:
    """A synthetic checkpoint in the Mask2Former layout: 3 levels, COCO-like class head, a backbone key."""
    rng = np.random.default_rng(seed)
    source = decoder(num_layers, num_queries)
    weights = {
        PREDICTOR_PREFIX + k: rng.standard_normal(tuple(v.shape)).astype(np.float32)
        for k, v in source.state_dict().items()
        if not k.startswith("class_head.")
    }
    weights[PREDICTOR_PREFIX + "level_embed.weight"] = rng.standard_normal((3, D)).astype(np.float32)
    weights[PREDICTOR_PREFIX + "class_embed.weight"] = rng.standard_normal((134, D)).astype(np.float32)
    weights["backbone.res2.0.conv1.weight"] = np.zeros((8, 8, 1, 1), np.float32)
    return weights


def write_pkl(path, weights, protocol=pickle.HIGHEST_PROTOCOL):
    path.write_bytes(
        pickle.dumps({"model": weights, "__author__": "Detectron2 Model Zoo"}, protocol=protocol)
    )
    return path


@pytest.mark.parametrize("protocol", [2, pickle.HIGHEST_PROTOCOL])
def test_weights_are_mapped_by_name(tmp_path, protocol):
    weights = detectron2_weights(num_layers=3)
    target = decoder(num_layers=2)
    class_head_before = {k: v.clone() for k, v in target.class_head.state_dict().items()}
    loaded = init_mask_decoder_from_mask2former(target, write_pkl(tmp_path / "m2f.pkl", weights, protocol))
    state = target.state_dict()
    assert "transformer_cross_attention_layers.1.multihead_attn.in_proj_weight" in loaded
    for key in loaded:
        expected = weights[PREDICTOR_PREFIX + key]
        if key == "level_embed.weight":
            expected = expected[1:2]  # the stride-16 level
        assert np.array_equal(state[key].numpy(), expected), key
    assert not any(k.startswith("class_head.") for k in loaded)
    for k, v in target.class_head.state_dict().items():
        assert torch.equal(v, class_head_before[k])


def test_missing_layers_and_wrong_shapes_are_user_errors(tmp_path):
    path = write_pkl(tmp_path / "m2f.pkl", detectron2_weights(num_layers=1))
    with pytest.raises(UserError, match="lacks keys.*transformer_cross_attention_layers.1"):
        init_mask_decoder_from_mask2former(decoder(num_layers=2), path)
    path = write_pkl(tmp_path / "q.pkl", detectron2_weights(num_layers=2, num_queries=4))
    with pytest.raises(
        UserError, match="query_feat.weight: checkpoint \\(4, 16\\) vs model \\(6, 16\\).*include_queries"
    ):
        init_mask_decoder_from_mask2former(decoder(num_queries=6), path)
    loaded = init_mask_decoder_from_mask2former(decoder(num_queries=6), path, include_queries=False)
    assert "query_feat.weight" not in loaded and "decoder_norm.weight" in loaded


class _WritesAFile:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


class _RunsAShellCommand:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


@pytest.mark.parametrize("payload_class", [_WritesAFile, _RunsAShellCommand])
def test_restricted_unpickler_refuses_code(tmp_path, payload_class):
    victim = tmp_path / "pwned"
    payload = {"model": {"x": np.zeros(2, np.float32), "evil": payload_class(str(victim))}, "__author__": "x"}
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(payload))
    with pytest.raises(UserError, match="refusing to load global"):
        load_detectron2_pickle(path)
    assert not victim.exists()


def test_payload_hidden_in_an_object_array_is_refused(tmp_path):
    victim = tmp_path / "pwned"
    hidden = np.empty(1, dtype=object)
    hidden[0] = _WritesAFile(str(victim))
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"model": {"w": hidden}}))
    with pytest.raises(UserError, match="refusing"):
        load_detectron2_pickle(path)
    assert not victim.exists()


def test_bad_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_detectron2_pickle(tmp_path / "absent.pkl")
    truncated = tmp_path / "truncated.pkl"
    truncated.write_bytes(pickle.dumps({"model": {"w": np.zeros(100, np.float32)}})[:50])
    with pytest.raises(UserError, match="cannot read"):
        load_detectron2_pickle(truncated)
    wrong_layout = tmp_path / "list.pkl"
    wrong_layout.write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(UserError, match="'model' entry"):
        load_detectron2_pickle(wrong_layout)


def test_paper_decoder_names_and_shapes_match_the_coco_r50_checkpoint():
    """Names / shapes of `sem_seg_head.predictor.*` in COCO R50 panoptic (see shared reference notes)."""
    from pano3d.model import Pano3D, pano3d_preset

    expected = {
        "decoder_norm.weight": (256,), "decoder_norm.bias": (256,),
        "query_feat.weight": (100, 256), "query_embed.weight": (100, 256),
    }  # fmt: skip
    for j in range(3):
        expected[f"mask_embed.layers.{j}.weight"] = (256, 256)
        expected[f"mask_embed.layers.{j}.bias"] = (256,)
    for i in range(9):
        for group, attn in (("transformer_self_attention_layers", "self_attn"),
                            ("transformer_cross_attention_layers", "multihead_attn")):  # fmt: skip
            expected[f"{group}.{i}.{attn}.in_proj_weight"] = (768, 256)
            expected[f"{group}.{i}.{attn}.in_proj_bias"] = (768,)
            expected[f"{group}.{i}.{attn}.out_proj.weight"] = (256, 256)
            expected[f"{group}.{i}.{attn}.out_proj.bias"] = (256,)
            expected[f"{group}.{i}.norm.weight"] = expected[f"{group}.{i}.norm.bias"] = (256,)
        ffn = f"transformer_ffn_layers.{i}"
        expected.update({f"{ffn}.linear1.weight": (2048, 256), f"{ffn}.linear1.bias": (2048,)})
        expected.update({f"{ffn}.linear2.weight": (256, 2048), f"{ffn}.linear2.bias": (256,)})
        expected[f"{ffn}.norm.weight"] = expected[f"{ffn}.norm.bias"] = (256,)
    with torch.device("meta"):
        model = Pano3D(pano3d_preset("paper_must3r"))
    ours = {
        k: tuple(v.shape)
        for k, v in model.head.decoder.state_dict().items()
        if not k.startswith(("class_head.", "level_embed."))
    }
    assert ours == expected
