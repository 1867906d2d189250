import json

import numpy as np
import pytest
from PIL import Image

from pano3d.errors import UserError
from pano3d.export.query import query_folder_names, relevance_overlay, write_query_outputs
from support.export_support import FRAMES, HEIGHT, WIDTH, make_prediction


def test_query_outputs_relevance_overlays_and_viewer_modes(tmp_path):
    pred = make_prediction()
    texts = ["a chair", "A chair!", "<b>lamp</b>"]
    embeddings = np.random.default_rng(3).normal(size=(3, 8)).astype(np.float32)
    relevance = write_query_outputs(pred, tmp_path, texts, embeddings)
    with np.load(tmp_path / "query" / "relevance.npz", allow_pickle=False) as data:
        assert list(data["texts"]) == texts
        np.testing.assert_allclose(data["relevance"], relevance, atol=2e-3)
    assert relevance.shape == (3, FRAMES, HEIGHT, WIDTH)
    folders = sorted(p.name for p in (tmp_path / "query").iterdir() if p.is_dir())
    assert folders == ["a_chair", "a_chair_1", "b_lamp_b"]
    assert Image.open(tmp_path / "query" / "a_chair" / "frame_000.jpg").size == (WIDTH, HEIGHT)
    page = (tmp_path / "viewer.html").read_text()
    block = page.split('id="pano3d-data">')[1].split("</script>")[0]
    assert [q["text"] for q in json.loads(block)["queries"]] == texts
    assert "<b>lamp" not in page


def test_relevance_overlay_goes_green_where_relevant():
    image = np.full((2, 2, 3), 100, np.uint8)
    out = relevance_overlay(image, np.array([[0.0, 1.0], [0.5, 2.0]]), top=1.0)
    np.testing.assert_array_equal(out[0, 0], [60, 60, 60])
    np.testing.assert_array_equal(out[0, 1], [40, 230, 60])
    np.testing.assert_array_equal(out[1, 1], out[0, 1])
    assert out[1, 0, 1] > out[0, 0, 1]


def test_query_errors():
    pred = make_prediction()
    with pytest.raises(UserError, match="embeddings"):
        write_query_outputs(pred, "/nonexistent", ["a"], np.ones((2, 8)))
    assert query_folder_names(["", "!!"]) == ["query", "query_1"]
