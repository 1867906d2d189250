"""PanSt3R's standard post-processing pass by pass (`inference.panst3r_stream`) equals the
whole-sequence one and the official code's outputs on the fixtures."""

from __future__ import annotations

import json

import pytest
import torch

from pano3d.errors import UserError
from pano3d.inference.panst3r_stream import StreamedStandard
from pano3d.panst3r.postprocess import panoptic_postprocess
from support.panst3r_support import FIXTURE, SCENES, scene

CALLS = {
    "standard_v1": ("standard_v1", {}),
    "standard_v2": ("standard_v2", {}),
    "standard_v1_loose": ("standard_v1", {"cls_threshold": 0.93, "overlap_threshold": 0.1}),
    "standard_v2_loose": ("standard_v2", {"cls_threshold": 0.93, "overlap_threshold": 0.1}),
}


def _streamed(method, logits, masks, sizes, **kwargs):
    standard = StreamedStandard(logits, method, **kwargs)
    while standard.racing:  # one pass over the views per official iteration
        for mask, size in zip(masks, sizes):
            standard.observe(mask, size)
        standard.end_pass()
    return [standard.labels_of(mask, size) for mask, size in zip(masks, sizes)], standard.segments


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("key", sorted(CALLS))
def test_streamed_standard_matches_official(name, key):
    method, kwargs = CALLS[key]
    data = scene(name)
    sizes = [tuple(s) for s in data["inputs"]["true_shape"].tolist()]
    masks = [data["outputs"][f"pred_masks/{i}"][0] for i in range(len(sizes))]
    logits = data["outputs"]["pred_logits"][0]
    pan, segments = _streamed(method, logits, masks, sizes, **kwargs)
    for i, view in enumerate(pan):
        official = data["postprocess"][f"{key}/pan/{i}"]
        assert torch.equal(torch.from_numpy(view).to(official.dtype), official), f"{key} view {i}"
    expected = json.loads((FIXTURE / f"{name}_segments.json").read_text())[key]
    assert segments == [{k: s[k] for k in ("id", "query_id", "category_id")} for s in expected]
    if key.endswith("loose"):
        assert segments


@pytest.mark.parametrize("method", ["standard_v1", "standard_v2"])
def test_streamed_standard_equals_the_whole_sequence_on_random_masks(method):
    gen = torch.Generator().manual_seed(3)
    logits = torch.randn(12, 4, generator=gen) * 3
    sizes = [(20, 28), (28, 20), (20, 28)]
    masks = [torch.randn(12, h // 2, w // 2, generator=gen) * 4 for h, w in sizes]
    loose = {"cls_threshold": 0.05, "overlap_threshold": 0.1}
    whole = panoptic_postprocess(method, logits, masks, sizes, **loose)
    pan, segments = _streamed(method, logits, masks, sizes, **loose)
    assert whole.segments and segments == whole.segments
    for a, b in zip(pan, whole.pan):
        assert torch.equal(torch.from_numpy(a), b.to(torch.int32))


def test_qubo_does_not_stream():
    with pytest.raises(UserError, match="without --stream"):
        StreamedStandard(torch.zeros(3, 2), "qubo")
