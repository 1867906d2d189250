"""PanSt3R post-processing: identical label maps and segment lists to the official functions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pano3d.panst3r import postprocess
from pano3d.panst3r.postprocess import _probabilities, panoptic_postprocess, qubo_weights, solve_qubo
from support.panst3r_support import FIXTURE, SCENES, scene

QUBO_SEED = 1004  # the fixture's np.random.seed before the official call
CALLS = {
    "standard_v1": ("standard_v1", {}),
    "standard_v2": ("standard_v2", {}),
    "standard_v1_loose": ("standard_v1", {"cls_threshold": 0.93, "overlap_threshold": 0.1}),
    "standard_v2_loose": ("standard_v2", {"cls_threshold": 0.93, "overlap_threshold": 0.1}),
}


def _official_inputs(name):
    data = scene(name)
    sizes = [tuple(s) for s in data["inputs"]["true_shape"].tolist()]
    masks = [data["outputs"][f"pred_masks/{i}"][0] for i in range(len(sizes))]
    return data["outputs"]["pred_logits"][0], masks, sizes


def _check(name, key, result):
    ref = scene(name)["postprocess"]
    segments = json.loads((FIXTURE / f"{name}_segments.json").read_text())[key]
    for i, pan in enumerate(result.pan):
        official = ref[f"{key}/pan/{i}"]
        assert torch.equal(pan.to(official.dtype), official), f"{key} view {i}"
        if f"{key}/conf/{i}" in ref:
            assert torch.allclose(result.conf[i], ref[f"{key}/conf/{i}"], rtol=1e-5, atol=1e-6)
    expected = [{k: v for k, v in s.items() if k != "category_name(added)"} for s in segments]
    assert len(result.segments) == len(expected)
    for got, want in zip(result.segments, expected):  # float32 scores: equal to rounding (thread count)
        assert got == pytest.approx(want, rel=1e-6)


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("key", sorted(CALLS))
def test_standard_matches_official(name, key):
    method, kwargs = CALLS[key]
    result = panoptic_postprocess(method, *_official_inputs(name), **kwargs)
    _check(name, key, result)
    if key.endswith("loose"):
        assert result.segments, "the loose thresholds must produce segments"


@pytest.mark.parametrize("name", SCENES)
def test_qubo_weights_match_official(name):
    logits, masks, sizes = _official_inputs(name)
    W = qubo_weights(_probabilities(masks, sizes))
    official = scene(name)["postprocess"]["trace/postprocess.weight_from_masks/0/out/W"].numpy()
    np.testing.assert_allclose(W, official, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("method", ["standard_v1", "standard_v2"])
def test_standard_is_the_same_for_every_query_chunk(monkeypatch, method):
    """The streaming pass over chunks of queries: same maps, confidences and segments whatever the
    chunk, including ties split across chunks (a duplicated query: the first one wins, as argmax)."""
    gen = torch.Generator().manual_seed(7)
    logits = torch.randn(9, 5, generator=gen) * 3
    masks = [torch.randn(9, 16, 16, generator=gen) * 4, torch.randn(9, 24, 16, generator=gen) * 4]
    logits[5], masks[0][5], masks[1][5] = logits[2], masks[0][2], masks[1][2]
    sizes = [(256, 256), (384, 256)]  # views of >= 2^16 pixels: the ones that are chunked
    results = []
    for pixels in (1, 2 * 256 * 384, 1 << 21):  # one query per chunk, two or three, all at once
        monkeypatch.setattr(postprocess, "_CHUNK_PIXELS", pixels)
        loose = {"cls_threshold": 0.05, "overlap_threshold": 0.1}
        results.append(panoptic_postprocess(method, logits, masks, sizes, **loose))
    first = results[0]
    assert first.segments and all(s["query_id"] != 5 for s in first.segments)
    for other in results[1:]:
        assert other.segments == first.segments
        for a, b in zip(first.pan + first.conf, other.pan + other.conf):
            assert torch.equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_qubo_matches_official(name):
    _check(name, "qubo", panoptic_postprocess("qubo", *_official_inputs(name), seed=QUBO_SEED))


def test_qubo_annealing_is_seeded_and_finds_the_optimum():
    rng = np.random.default_rng(3)
    W = rng.normal(size=(6, 6)).astype(np.float32)
    W = (W + W.T) / 2
    x1, e1 = solve_qubo(W, np.random.RandomState(5), num_iters=500, redo=4)
    x2, e2 = solve_qubo(W, np.random.RandomState(5), num_iters=500, redo=4)
    assert np.array_equal(x1, x2) and e1 == e2
    brute = min(
        (float(x @ W @ x + 1e-3 * x.mean()), tuple(x))
        for x in (np.array([(b >> i) & 1 for i in range(6)]) for b in range(64))
    )
    assert e1 == pytest.approx(brute[0], abs=1e-6)


def test_unknown_method_is_refused():
    logits, masks, sizes = _official_inputs("land6")
    with pytest.raises(ValueError, match="unknown post-processing"):
        panoptic_postprocess("v3", logits, masks, sizes)
