import dataclasses
import json

import numpy as np
import pytest

import pano3d
from pano3d.app.query import MAX_QUERIES, run_query, segment_relevance
from pano3d.app.sessions import SessionStore
from pano3d.errors import UserError
from pano3d.prediction import Prediction
from support.export_support import make_prediction


@pytest.fixture
def session(tmp_path):
    store = SessionStore(root=tmp_path / "sessions")
    session = store.get("tab")
    yield session
    store.close_all()


def _viewer_queries(session) -> list[str]:
    page = (session.result_dir / "viewer.html").read_text()
    block = page.split('<script type="application/json" id="pano3d-data">')[1].split("</script>")[0]
    return [q["text"] for q in json.loads(block)["queries"]]


def test_segment_relevance_is_the_mean_over_confident_pixels():
    prediction = make_prediction()
    rng = np.random.default_rng(3)
    relevance = rng.uniform(size=prediction.confidence.shape)
    valid = prediction.confidence >= 2.0
    ranked = segment_relevance(prediction, relevance, valid)
    assert [r.relevance for r in ranked] == sorted((r.relevance for r in ranked), reverse=True)
    for row in ranked:
        mask = valid & (prediction.instance == row.id)
        assert row.pixels == mask.sum() and row.relevance == pytest.approx(relevance[mask].mean())
    assert {r.id for r in ranked} == {s.id for s in prediction.segments}


def test_queries_write_what_pano3d_query_writes_and_rank_segments(session):
    prediction = dataclasses.replace(make_prediction(), text_encoder="hash:8")
    pano3d.save(prediction, session.result_dir)
    with pytest.raises(UserError, match="type a query"):
        run_query(session, "   ")
    with pytest.raises(UserError, match="at most 200"):
        run_query(session, "x" * 201)
    found = run_query(session, " chair ")
    assert found.text == "chair" and found.mode_index == 0 and _viewer_queries(session) == ["chair"]
    saved = Prediction.load(session.result_dir)
    relevance = saved.query(["chair"])[0]
    valid = saved.confidence >= saved.min_confidence
    assert found.top == pytest.approx(float(relevance[valid].max()), rel=1e-5)
    best = max(segment_relevance(saved, relevance, valid), key=lambda r: r.relevance)
    assert found.segments[0].id == best.id
    assert sorted(p.name for p in (session.result_dir / "query" / found.overlay_folder).iterdir()) == [
        "frame_000.jpg",
        "frame_001.jpg",
        "frame_002.jpg",
    ]
    assert run_query(session, "table").mode_index == 1
    assert run_query(session, "chair").mode_index == 1  # asked again: moved to the end
    assert _viewer_queries(session) == session.queries == ["table", "chair"]
    for i in range(MAX_QUERIES + 1):
        run_query(session, f"thing {i}")
    assert len(_viewer_queries(session)) == MAX_QUERIES and session.queries[-1] == f"thing {MAX_QUERIES}"


def test_queries_need_a_result_with_query_data(session):
    with pytest.raises(UserError, match="reconstruct some photos first"):
        run_query(session, "chair")
    dense = dataclasses.replace(make_prediction(), query_embeddings=None, query_mask_logits=None)
    pano3d.save(dense, session.result_dir)
    with pytest.raises(UserError, match="dense class head"):
        run_query(session, "chair")
