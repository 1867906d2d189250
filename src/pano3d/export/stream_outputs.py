"""Every output of a normal prediction for a `predict --stream` folder, in flat memory.

`stream_predict` leaves OUT/frames/<name>.npz (one per frame), OUT/points.ply (every kept point),
OUT/meta.json and OUT/queries.npz. `write_stream_outputs` then reads the frames one at a time:

- semantic/, instance/, panoptic/ PNGs and overlay/ JPEGs for every frame, and panoptic.json;
- a subsample of at most `max_frames` evenly spaced frames becomes an ordinary `Prediction`
  (predictions.npz, so `pano3d query OUT` works, on those frames), from which the viewer, the
  GLB scenes and the COLMAP model are written;
- segments.json: the point counts of the whole stream (meta.json), boxes from the subsample.

Memory is bounded by the subsample, not by the length of the stream.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from pano3d.export.label_images import write_label_images
from pano3d.export.names import frame_file_stems
from pano3d.export.segments import coco_panoptic_document, segments_document, write_json
from pano3d.export.writer import ExportOptions, write_outputs
from pano3d.prediction import NPZ_NAME, Prediction, Segment
from pano3d.utils.atomic import follow_umask

DEFAULT_MAX_FRAMES = 64
SUBSAMPLE_OUTPUTS = ("viewer.html", "scene_rgb.glb", "scene_semantic.glb", "scene_instance.glb", "colmap")


def stream_segments(meta: dict) -> list[Segment]:
    """The segments of a stream (query-based ids, see `pano3d.inference.streaming`)."""
    return [
        Segment(
            id=int(entry["id"]),
            class_id=int(entry["class_id"]),
            class_name=str(entry["class_name"]),
            is_thing=bool(entry["is_thing"]),
            score=float(entry["max_score"]),
            query_indices=[int(entry["id"]) - 1] if entry["is_thing"] else [],
            point_count=int(entry["point_count"]),
        )
        for entry in meta["instances"]
        if entry["class_id"] is not None
    ]


def _frame_prediction(arrays: list[dict], names: list[str], meta: dict, queries: dict, **extra) -> Prediction:
    """A `Prediction` of some frames of the stream (arrays: their frames/<name>.npz contents)."""
    has_masks = all("mask_logits" in a for a in arrays)
    return Prediction(
        images=np.stack([a["image"] for a in arrays]),
        points=np.stack([a["points"] for a in arrays]),
        confidence=np.stack([a["confidence"] for a in arrays]),
        camera_poses=np.stack([a["camera_pose"] for a in arrays]),
        intrinsics=np.stack([a["intrinsics"] for a in arrays]),
        semantic=np.stack([a["semantic"] for a in arrays]),
        instance=np.stack([a["instance"] for a in arrays]),
        segments=stream_segments(meta),
        class_names=list(meta["class_names"]),
        is_thing=np.asarray(meta["is_thing"], bool),
        frame_names=list(names),
        query_mask_logits=np.stack([a["mask_logits"] for a in arrays], axis=1) if has_masks else None,
        query_embeddings=queries.get("query_embeddings") if has_masks else None,
        query_class_logits=queries.get("query_class_logits"),
        logit_scale=float(queries["logit_scale"]) if has_masks and "logit_scale" in queries else None,
        depth=np.stack([a["depth"] for a in arrays]),
        **extra,
    )


def _read(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def write_stream_outputs(
    out_dir: str | Path,
    min_confidence: float,
    max_frames: int = DEFAULT_MAX_FRAMES,
    text_encoder: str = "",
    text_template: str = "{}",
) -> Prediction:
    """Add every output of a normal prediction to the stream folder `out_dir`; returns the
    subsample `Prediction` (the one saved as predictions.npz)."""
    out_dir = Path(out_dir)
    meta = json.loads((out_dir / "meta.json").read_text())
    queries = _read(out_dir / "queries.npz") if (out_dir / "queries.npz").exists() else {}
    names = list(meta["frame_names"])
    stems = frame_file_stems(names)
    extra = {"min_confidence": min_confidence, "text_encoder": text_encoder, "text_template": text_template}
    count = len(names)
    chosen = set(np.linspace(0, count - 1, min(count, max_frames)).round().astype(int).tolist())
    images, annotations, kept = [], [], []
    encoding = "none"
    for index, (name, stem) in enumerate(zip(names, stems)):
        arrays = _read(out_dir / "frames" / f"{name}.npz")
        one = _frame_prediction([arrays], [name], meta, queries, **extra)
        encoding = write_label_images(one, out_dir, [stem])
        document = coco_panoptic_document(one, [stem])
        images += document["images"]
        annotations += document["annotations"]
        if index in chosen:
            kept.append((name, arrays))
    document.update(images=images, annotations=annotations)
    write_json(out_dir / "panoptic.json", document)
    sample = _frame_prediction([a for _, a in kept], [n for n, _ in kept], meta, queries, **extra)
    sample.notes.append(f"streamed {count} frames; this file holds {len(kept)} of them, evenly spaced")
    with tempfile.TemporaryDirectory(dir=out_dir.parent) as scratch:
        written = write_outputs(sample, Path(scratch) / "sample", ExportOptions(label_images=False))
        for name in (*SUBSAMPLE_OUTPUTS, NPZ_NAME):
            if (written / name).exists():
                shutil.move(str(written / name), out_dir / name)
        boxes = json.loads((written / "segments.json").read_text())["segments"]
    by_id = {s["id"]: s for s in boxes}
    segments = []
    for segment in sample.segments:
        box = by_id.get(segment.id, {})
        segment.box_min, segment.box_max = box.get("box_min"), box.get("box_max")
        segments.append(segment)
    write_json(
        out_dir / "segments.json",
        segments_document(sample, segments, min_confidence, encoding)
        | {"boxes_from": f"{len(kept)} evenly spaced frames of {count}"},
    )
    follow_umask(out_dir, directory=True)
    return sample

