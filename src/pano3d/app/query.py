"""Open-vocabulary queries in `pano3d app`: the library calls of `pano3d query`, plus a ranking of
the segments by relevance.

`run_query` reads the session's result with `Prediction.load`, embeds every text queried so far
with `embed_texts` (the text encoder recorded with the prediction) and writes them with
`write_query_outputs`: result/query/ and a viewer.html with one relevance mode per text, exactly
what `pano3d query OUT TEXT...` writes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pano3d.app.sessions import Session
from pano3d.errors import UserError
from pano3d.export.query import query_folder_names, write_query_outputs
from pano3d.prediction import Prediction
from pano3d.text.cache import embed_texts

MAX_QUERY_LENGTH = 200
MAX_QUERIES = 6  # texts kept per result (the oldest is dropped): each adds a relevance map per pixel


@dataclass
class SegmentRelevance:
    """A segment's mean relevance over its confident pixels."""

    id: int
    class_name: str
    score: float
    relevance: float
    pixels: int


@dataclass
class QueryResult:
    """The relevance of the newest text: its viewer mode index, the maximum over confident pixels,
    the share of them above half of it, the ranked segments and frames."""

    text: str
    mode_index: int
    top: float
    share: float
    segments: list[SegmentRelevance] = field(default_factory=list)
    frames: list[tuple[str, float]] = field(default_factory=list)
    overlay_folder: str = ""


def check_query_text(text: str) -> str:
    text = (text or "").strip()
    if not text:
        raise UserError("type a query first, e.g. 'a chair'")
    if len(text) > MAX_QUERY_LENGTH:
        raise UserError(f"a query is at most {MAX_QUERY_LENGTH} characters, this one has {len(text)}")
    return text


def segment_relevance(prediction, relevance: np.ndarray, valid: np.ndarray) -> list[SegmentRelevance]:
    """Segments ranked by mean relevance. relevance (N, H, W) float; valid (N, H, W) bool (the
    confident pixels). Segments without a valid pixel are left out."""
    ids = prediction.instance[valid]
    values = relevance[valid].astype(np.float64)
    top_id = max([s.id for s in prediction.segments], default=0)
    counts = np.bincount(ids, minlength=top_id + 1)
    sums = np.bincount(ids, weights=values, minlength=top_id + 1)
    ranked = [
        SegmentRelevance(
            s.id, s.class_name, float(s.score), float(sums[s.id] / counts[s.id]), int(counts[s.id])
        )
        for s in prediction.segments
        if counts[s.id] > 0
    ]
    return sorted(ranked, key=lambda r: -r.relevance)


def run_query(session: Session, text: str, top: int = 5) -> QueryResult:
    """Add `text` to the session's queries, rewrite result/query/ and the viewer; rank segments."""
    text = check_query_text(text)
    if not session.has_result():
        raise UserError("reconstruct some photos first; then query the result")
    prediction = Prediction.load(session.result_dir)
    if not prediction.has_queries:
        raise UserError(
            "this model has a dense class head and no query embeddings: open-vocabulary queries need "
            "a model with the text class head"
        )
    if not prediction.text_encoder:
        raise UserError("the result does not record its text encoder; queries are not possible")
    texts = [t for t in session.queries if t != text] + [text]
    texts = texts[-MAX_QUERIES:]
    embeddings = embed_texts(texts, prediction.text_encoder, prediction.text_template)
    relevance = write_query_outputs(prediction, session.result_dir, texts, embeddings)[-1]
    session.queries = texts
    session.version += 1
    session.zip_path.unlink(missing_ok=True)
    valid = prediction.confidence >= prediction.min_confidence
    points = relevance[valid]
    peak = float(points.max()) if points.size else 0.0
    share = float((points >= 0.5 * peak).mean()) if points.size and peak > 0 else 0.0
    per_frame = relevance.reshape(len(relevance), -1).mean(axis=1)
    order = np.argsort(-per_frame)[:top]
    return QueryResult(
        text=text,
        mode_index=len(texts) - 1,
        top=peak,
        share=share,
        segments=segment_relevance(prediction, relevance, valid)[:top],
        frames=[(prediction.frame_names[i], float(per_frame[i])) for i in order],
        overlay_folder=query_folder_names(texts)[-1],
    )
