"""Outputs of an open-vocabulary query: OUT/query/ (relevance maps and overlays) + viewer modes.

    OUT/query/relevance.npz          texts (T,) str, relevance (T, N, H, W) float16
    OUT/query/<text>/<frame>.jpg     the frame in grey, turning green where the text is relevant

The relevance formula is in `pano3d.prediction.record`. OUT/query/ is replaced atomically,
then OUT/viewer.html is rewritten (atomically) with one "Query" colour mode per text.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.errors import UserError
from pano3d.export.names import frame_file_stems
from pano3d.export.writer import ExportOptions, write_viewer_file
from pano3d.prediction import Prediction
from pano3d.utils.atomic import atomic_dir

RELEVANT_GREEN = np.array([40.0, 230.0, 60.0])


def relevance_overlay(image: np.ndarray, relevance: np.ndarray, top: float) -> np.ndarray:
    """(H, W, 3) uint8 frame + (H, W) relevance -> (H, W, 3) uint8: grey frame blended to green
    in proportion to relevance / top (clipped to [0, 1])."""
    grey = image.astype(np.float32).mean(axis=-1, keepdims=True).repeat(3, axis=-1) * 0.6
    weight = np.clip(relevance / max(top, 1e-12), 0.0, 1.0)[..., None]
    return np.round(grey * (1 - weight) + RELEVANT_GREEN * weight).astype(np.uint8)


def query_folder_names(texts: list[str]) -> list[str]:
    """A safe, unique folder name per query text."""
    slugs = [re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:60] or "query" for text in texts]
    return frame_file_stems(slugs)


def write_query_outputs(
    prediction: Prediction,
    out_dir: str | Path,
    texts: list[str],
    text_embeddings: np.ndarray,
    options: ExportOptions | None = None,
) -> np.ndarray:
    """Write OUT/query/ and the viewer's query modes for `texts` ((T, D) embeddings); returns the
    (T, N, H, W) relevance."""
    if len(texts) != len(text_embeddings):
        raise UserError(f"{len(texts)} query texts but {len(text_embeddings)} text embeddings")
    if not texts:
        raise UserError("no query text given; pass at least one, e.g. 'a chair'")
    out_dir = Path(out_dir)
    relevance = prediction.relevance(text_embeddings)
    stems = frame_file_stems(prediction.frame_names)
    with atomic_dir(out_dir / "query") as tmp:
        np.savez(
            tmp / "relevance.npz", texts=np.array(texts, np.str_), relevance=relevance.astype(np.float16)
        )
        for folder, maps in zip(query_folder_names(texts), relevance):
            (tmp / folder).mkdir()
            top = float(maps.max(initial=0.0))
            for image, frame_map, stem in zip(prediction.images, maps, stems):
                overlay = relevance_overlay(image, frame_map, top)
                Image.fromarray(overlay).save(tmp / folder / f"{stem}.jpg", quality=90)
    viewer_options = replace(options or ExportOptions(), query_texts=list(texts), query_text_embeddings=None)
    write_viewer_file(prediction, out_dir / "viewer.html", viewer_options, relevance)
    return relevance
