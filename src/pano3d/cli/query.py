"""`pano3d query OUT "rice cooker" "parquet" ...`: open-vocabulary relevance on a prediction."""

from __future__ import annotations

import argparse
import sys

from pano3d.cli.checks import at_least, existing
from pano3d.errors import UserError

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "open-vocabulary queries on a 'pano3d predict' output: 2D relevance maps and 3D relevance"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", help="the output folder of 'pano3d predict'")
    parser.add_argument("texts", nargs="+", help="free-text queries, e.g. 'rice cooker' 'parquet'")
    parser.add_argument(
        "--text-encoder", help="override the text encoder recorded with the prediction (e.g. minilm)"
    )
    parser.add_argument("--top", type=at_least(1), default=3, help="frames listed per query (default 3)")


def run(args: argparse.Namespace) -> int:
    texts = [t.strip() for t in args.texts]
    if any(not t for t in texts):
        raise UserError("empty query text; pass non-empty strings such as 'a chair'")
    if any(len(t) > 200 for t in texts):
        raise UserError("query texts must be at most 200 characters")
    existing(args.output, "prediction folder")  # before torch is imported (start-up time)
    import numpy as np

    from pano3d.export.query import write_query_outputs
    from pano3d.prediction import Prediction
    from pano3d.text.cache import embed_texts

    prediction = Prediction.load(args.output)
    if not prediction.has_queries:
        raise UserError(
            f"{args.output} holds no query embeddings (the model has a dense class head); "
            "open-vocabulary queries need a model with the text class head"
        )
    spec = args.text_encoder or prediction.text_encoder
    if not spec:
        raise UserError("the prediction does not record its text encoder; pass --text-encoder minilm")
    embeddings = embed_texts(texts, spec, prediction.text_template)
    if embeddings.shape[1] != prediction.query_embeddings.shape[1]:
        raise UserError(
            f"text encoder {spec!r} gives {embeddings.shape[1]}-d embeddings but the model's text space is "
            f"{prediction.query_embeddings.shape[1]}-d; use the encoder the model was trained with"
        )
    relevance = write_query_outputs(prediction, args.output, texts, embeddings)
    valid = prediction.kept()
    for text, maps in zip(texts, relevance):
        per_frame = maps.reshape(len(maps), -1).mean(axis=1)
        order = np.argsort(-per_frame)[: args.top]
        points = maps[valid]
        top = float(points.max()) if points.size else 0.0
        share = float((points >= 0.5 * top).mean()) if points.size and top > 0 else 0.0
        frames = ", ".join(f"{prediction.frame_names[i]} ({per_frame[i]:.2f})" for i in order)
        sys.stdout.write(
            f"{text!r}: max relevance {top:.2f}, {share:.1%} of points above half of it; "
            f"top frames: {frames}\n"
        )
    sys.stdout.write(f"wrote {args.output}/query/ and updated {args.output}/viewer.html\n")
    return 0
