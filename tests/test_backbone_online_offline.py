"""The official offline sequence (linspace keyframes, memory batches, refinement, mixed sizes)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from pano3d.backbones.online.offline import (
    encode_views,
    group_by_size,
    inference_multi_ar,
    memory_batches,
    official_keyframes,
    reconstruct_offline,
)
from test_backbone_online import fixture_model, rel_err

FIXTURES = Path(__file__).parent / "fixtures" / "must3r"
FIELDS = (("pts3d", "points"), ("conf", "conf"), ("c2w", "camera_pose"))


@pytest.fixture(scope="module")
def model():
    return fixture_model("kv_fb")


@pytest.fixture(scope="module")
def inputs():
    return load_file(FIXTURES / "inputs.safetensors")


@pytest.fixture(scope="module")
def expected():
    return load_file(FIXTURES / "offline_api.safetensors")


def test_schedule_helpers_match_the_demo_defaults():
    assert official_keyframes(5, 3) == [0, 2, 4]
    assert official_keyframes(3, 10) == [0, 1, 2]
    assert memory_batches(3, init_num_images=2, batch_num_views=1) == [2, 1]
    assert memory_batches(7, init_num_images=2, batch_num_views=3) == [2, 3, 2]
    assert memory_batches(1) == [1]
    assert group_by_size([(64, 48), (48, 64), (48, 64)]) == [[1, 2], [0]]
    assert group_by_size([(48, 64)] * 3, max_batch=2) == [[0, 1], [2]]


def _stack(preds, ids, attr):
    return torch.stack([getattr(preds[i], attr) for i in ids])


@pytest.mark.parametrize("refinements", [0, 1])
def test_offline_linseq_matches_official(model, inputs, expected, refinements):
    images = list(inputs["sq64.img"])
    result = reconstruct_offline(
        model, images, num_mem_images=3, normalized=True, num_refinements=refinements
    )
    assert result.keyframes == [0, 2, 4] and result.order == [0, 2, 4, 1, 3]
    prefix = f"api_ref{refinements}"
    for theirs, ours in FIELDS:
        got = _stack(result.views, result.order, ours)
        tol = 1e-4
        if theirs == "c2w":
            assert (got - expected[f"{prefix}.render.{theirs}"]).abs().max() < tol
        else:
            assert rel_err(got, expected[f"{prefix}.render.{theirs}"]) < tol
    focal = _stack(result.views, result.order, "focal")
    assert (focal - expected[f"{prefix}.render.focal"]).abs().max() < 1e-4
    if refinements == 0:
        for theirs, ours in FIELDS:
            got = _stack(result.memory_pass, result.keyframes, ours)
            assert (got - expected[f"api_ref0.mem_pass.{theirs}"]).abs().max() <= 1e-4 * max(
                1.0, float(expected[f"api_ref0.mem_pass.{theirs}"].abs().max())
            )
        assert result.memory.counters == (3, 3, 48)


def test_refinement_changes_the_prediction_but_not_the_memory_size(model, inputs):
    images = list(inputs["sq64.img"])
    plain = reconstruct_offline(model, images, num_mem_images=3, normalized=True)
    refined = reconstruct_offline(model, images, num_mem_images=3, normalized=True, num_refinements=1)
    assert refined.memory.num_tokens == plain.memory.num_tokens
    assert torch.equal(refined.memory.layer(0)[:, :16], plain.memory.layer(0)[:, :16])  # reference kept
    assert not torch.allclose(refined.memory.layer(0)[:, 16:], plain.memory.layer(0)[:, 16:])
    assert not torch.allclose(refined.views[1].points, plain.views[1].points)


def test_mixed_aspect_ratios_match_official(model, inputs, expected):
    mixed = [
        inputs["land48x64.img"][0],
        inputs["port64x48.img"][0],
        inputs["land48x64.img"][1],
        inputs["land48x64.img"][2],
    ]
    encoded = encode_views(model, mixed, normalized=True)
    sizes = [tuple(image.shape[-2:]) for image in mixed]
    _, rendered, memory = inference_multi_ar(model, encoded, sizes, [2, 1])
    assert memory.labels[0, :12].eq(0).all()  # the landscape view comes first (sorted sizes)
    for i in range(4):
        assert rendered[i].points.shape == expected[f"api_mixed.render.{i}.pts3d"].shape
        assert rel_err(rendered[i].points, expected[f"api_mixed.render.{i}.pts3d"]) < 1e-4
        assert rel_err(rendered[i].conf, expected[f"api_mixed.render.{i}.conf"]) < 1e-4
        assert (rendered[i].camera_pose - expected[f"api_mixed.render.{i}.c2w"]).abs().max() < 1e-4
        assert (rendered[i].focal - expected[f"api_mixed.render.{i}.focal"]).abs().max() < 1e-4


def test_render_once_keeps_memory_pass_keyframes(model, inputs):
    images = list(inputs["sq64.img"])
    result = reconstruct_offline(model, images, num_mem_images=3, normalized=True, render_once=True)
    assert sorted(result.views) == [0, 1, 2, 3, 4]
    assert result.views[2] is result.memory_pass[2]
