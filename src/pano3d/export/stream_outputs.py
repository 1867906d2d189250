"""The `predict --stream` output folder: its layout, its records, and its finishing pass.

This module is the one owner of the folder (the inference side, `pano3d.inference.streaming`,
writes through it; readers such as `pano3d query` read predictions.npz):

    OUT/frames/<name>.npz  `StreamFrame`: one frame's arrays (FRAME_KEYS)
    OUT/points.ply         every kept point of every frame (`pano3d.export.ply` layout), appended
                           frame by frame; the vertex count is patched into the header at the end
    OUT/meta.json          `StreamMeta`: frame names, keyframes (frame numbers), classes,
                           instances, notes, timings, peak RSS of the whole run
    OUT/queries.npz        the query arrays of the keyframe pass (`pano3d query`)
    semantic/ instance/ panoptic/ overlay/ panoptic.json   every frame, as a normal prediction
    predictions.npz, viewer.html, scene_*.glb, colmap/, segments.json
                           from `max_sample_frames` evenly spaced frames (bounded memory);
                           segments.json's point counts are the whole stream's

`finish_stream_folder` is the finishing pass: it reads the frames one at a time, lets the caller
finish each (far points, final labels), rewrites it, appends its kept points to the PLY, writes its
label images and keeps the sample frames. Memory is bounded by one frame plus the sample.
Everything happens inside the caller's temporary folder (`pano3d.utils.atomic.atomic_dir`), so
the whole folder appears under one rename.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from pano3d.export.label_images import write_label_images
from pano3d.export.names import frame_file_stems
from pano3d.export.ply import VERTEX_DTYPE, ply_header
from pano3d.export.segments import coco_panoptic_document, segments_document, write_json
from pano3d.export.writer import ExportOptions, write_outputs
from pano3d.prediction import NPZ_NAME, Prediction, Segment, kept_points

FRAMES_DIR = "frames"
META_NAME = "meta.json"
QUERIES_NAME = "queries.npz"
PLY_NAME = "points.ply"
SUBSAMPLE_OUTPUTS = ("viewer.html", "scene_rgb.glb", "scene_semantic.glb", "scene_instance.glb", "colmap")
_COUNT_WIDTH = 12  # the vertex count is written zero-padded to this width, then patched in place


@dataclass
class StreamFrame:
    """OUT/frames/<name>.npz: image (H, W, 3) uint8, points (H, W, 3) f4 world, confidence (H, W)
    f4 (0: dropped), depth (H, W) f4, semantic (H, W) i4 (-1 none), instance (H, W) i4 (0 none),
    camera_pose (4, 4) f4 camera-to-world, intrinsics (3, 3) f4, mask_logits (K, h, w) (float16;
    float32 for PanSt3R, whose official post-processing reads them back)."""

    image: np.ndarray
    points: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    camera_pose: np.ndarray
    intrinsics: np.ndarray
    mask_logits: np.ndarray

    def save(self, path: Path, compress: bool = False) -> None:
        (np.savez_compressed if compress else np.savez)(path, **asdict(self))

    @classmethod
    def load(cls, path: Path) -> StreamFrame:
        with np.load(path, allow_pickle=False) as data:
            return cls(**{key: data[key] for key in FRAME_KEYS})

    @staticmethod
    def load_key(path: Path, key: str) -> np.ndarray:
        """One array of a frame file (an uncompressed npz reads only that member)."""
        with np.load(path, allow_pickle=False) as data:
            return data[key]


FRAME_KEYS = tuple(f.name for f in fields(StreamFrame))


@dataclass
class StreamInstance(Segment):
    """One instance of a stream (meta.json "instances"): a `Segment` whose score is its best
    per-chunk score and whose point count is over the whole stream, plus the frames it is kept in."""

    frames: int = 0


@dataclass
class StreamMeta:
    """OUT/meta.json. keyframes: frame numbers of the keyframe pass (None: given as images);
    instance_ids: how ids are numbered; notes: what a normal prediction's notes say; seconds /
    frames_per_second: the whole run, decoding to the last file written; peak_rss_mb: the
    process's peak over the whole run (exports included); refinement: what `--refine` did (the
    `RefineReport` of the keyframes, `pano3d.inference.stream_refine`), None without it."""

    num_frames: int
    frame_names: list[str]
    keyframes: list[int] | None
    size: list[int]
    precision: str
    precision_notes: list[str]
    class_names: list[str]
    is_thing: list[bool]
    instance_ids: str
    num_queries: int
    min_confidence: float
    text_encoder: str = ""
    text_template: str = "{}"
    notes: list[str] = field(default_factory=list)
    instances: list[StreamInstance] = field(default_factory=list)
    num_points: int = 0
    seconds: float = 0.0
    frames_per_second: float = 0.0
    peak_rss_mb: float = 0.0
    rss_mb_after_chunk: list[tuple[int, float]] = field(default_factory=list)
    refinement: dict | None = None

    def write(self, folder: Path) -> None:
        (Path(folder) / META_NAME).write_text(json.dumps(asdict(self), indent=1) + "\n")

    @classmethod
    def read(cls, folder: Path) -> StreamMeta:
        data = json.loads((Path(folder) / META_NAME).read_text())
        data["instances"] = [StreamInstance(**entry) for entry in data.get("instances", [])]
        return cls(**data)


def frame_path(folder: Path, name: str) -> Path:
    return Path(folder) / FRAMES_DIR / f"{name}.npz"


class PlyAppender:
    """Append vertices to a binary PLY through one handle; `close()` patches the vertex count."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.count = 0
        self._handle = open(self.path, "wb")  # noqa: SIM115  (closed in close())
        self._handle.write(ply_stream_header(0))

    def append(self, xyz: np.ndarray, rgb: np.ndarray, confidence, semantic, instance) -> None:
        vertices = np.empty(len(xyz), VERTEX_DTYPE)
        for axis, name in enumerate("xyz"):
            vertices[name] = xyz[:, axis]
        for channel, name in enumerate(("red", "green", "blue")):
            vertices[name] = rgb[:, channel]
        vertices["confidence"] = confidence
        vertices["semantic"] = semantic
        vertices["instance"] = instance
        self._handle.write(vertices.tobytes())
        self.count += len(vertices)

    def close(self) -> None:
        if self._handle.closed:
            return
        self._handle.seek(0)
        self._handle.write(ply_stream_header(self.count))
        self._handle.close()


def ply_stream_header(num_points: int) -> bytes:
    """PLY header with a fixed-width (zero-padded) vertex count, so it can be rewritten in place."""
    return ply_header(num_points, count_width=_COUNT_WIDTH, comment="written by pano3d (streaming)")


def stream_segments(meta: StreamMeta) -> list[Segment]:
    """The segments of a stream (its instances kept in some frame), point counts over the whole stream."""
    names = [f.name for f in fields(Segment)]
    return [
        Segment(**{name: getattr(entry, name) for name in names}) for entry in meta.instances if entry.frames
    ]


def frames_prediction(
    frames: list[StreamFrame], names: list[str], meta: StreamMeta, queries: dict
) -> Prediction:
    """A `Prediction` of some frames of the stream."""
    has_queries = "query_embeddings" in queries and "logit_scale" in queries
    return Prediction(
        images=np.stack([f.image for f in frames]),
        points=np.stack([f.points for f in frames]),
        confidence=np.stack([f.confidence for f in frames]),
        camera_poses=np.stack([f.camera_pose for f in frames]),
        intrinsics=np.stack([f.intrinsics for f in frames]),
        semantic=np.stack([f.semantic for f in frames]),
        instance=np.stack([f.instance for f in frames]),
        segments=stream_segments(meta),
        class_names=list(meta.class_names),
        is_thing=np.asarray(meta.is_thing, bool),
        frame_names=list(names),
        query_mask_logits=np.stack([f.mask_logits for f in frames], axis=1).astype(np.float16),
        query_embeddings=queries.get("query_embeddings") if has_queries else None,
        query_class_logits=queries.get("query_class_logits"),
        query_scores=queries.get("query_scores"),
        logit_scale=float(queries["logit_scale"]) if has_queries else None,
        depth=np.stack([f.depth for f in frames]),
        min_confidence=meta.min_confidence,
        text_encoder=meta.text_encoder,
        text_template=meta.text_template,
        notes=list(meta.notes),
        refinement=meta.refinement,
    )


def _panoptic_classes(meta: StreamMeta) -> np.ndarray:
    """instance id -> the class of its instance (-1: none): the PLY's panoptic labelling."""
    top = max([entry.id for entry in meta.instances], default=0)
    lookup = np.full(top + 1, -1, np.int32)
    for entry in meta.instances:
        lookup[entry.id] = entry.class_id
    return lookup


def _frame_points(frame: StreamFrame, kept: np.ndarray, budget: int | None, seed: int) -> np.ndarray:
    """Flat indices of the frame's kept pixels written to the PLY (at most `budget`, seeded)."""
    index = np.flatnonzero(kept.ravel())
    if budget is not None and len(index) > budget:
        index = np.sort(np.random.default_rng(seed).choice(index, budget, replace=False))
    return index


@dataclass
class FinishOptions:
    """max_sample_frames: frames of predictions.npz and the viewer / GLB / COLMAP exports;
    frame_point_budget: PLY points per frame (None: every kept point); keep_frames: leave
    OUT/frames/ (else removed after the pass); compress: zip the rewritten frame files."""

    max_sample_frames: int = 16
    frame_point_budget: int | None = None
    keep_frames: bool = True
    compress: bool = False


def finish_stream_folder(
    folder: Path,
    meta: StreamMeta,
    queries: dict,
    finish_frame: Callable[[int, StreamFrame], StreamFrame],
    options: FinishOptions,
    closing_notes: Callable[[], list[str]] | None = None,
) -> Prediction:
    """The finishing pass over `folder` (module doc); fills meta's instance counts and num_points
    (and its notes with `closing_notes()`, what the pass found) and writes queries.npz; returns the
    sample `Prediction` (the one saved as predictions.npz).
    meta.json is left to the caller (it records the whole run's time and peak memory)."""
    folder = Path(folder)
    names = list(meta.frame_names)
    stems = frame_file_stems(names)
    count = len(names)
    chosen = set(
        np.linspace(0, count - 1, min(count, options.max_sample_frames)).round().astype(int).tolist()
    )
    by_id = {entry.id: entry for entry in meta.instances}
    classes = _panoptic_classes(meta)
    ply = PlyAppender(folder / PLY_NAME)
    images, annotations, sample, sample_names = [], [], [], []
    encoding, document = "none", {}
    try:
        for index, (name, stem) in enumerate(zip(names, stems)):
            path = frame_path(folder, name)
            frame = finish_frame(index, StreamFrame.load(path))
            if options.keep_frames:
                frame.save(path, options.compress)
            kept = kept_points(frame.points, frame.confidence, meta.min_confidence)
            flat = _frame_points(frame, kept, options.frame_point_budget, index)
            instance = frame.instance.ravel()[flat]
            ply.append(
                frame.points.reshape(-1, 3)[flat], frame.image.reshape(-1, 3)[flat],
                frame.confidence.ravel()[flat], classes[instance], instance,
            )  # fmt: skip
            ids, counts = np.unique(frame.instance[kept], return_counts=True)
            for inst, n in zip(ids.tolist(), counts.tolist()):
                if inst in by_id:
                    by_id[inst].point_count += n
                    by_id[inst].frames += 1
            one = frames_prediction([frame], [name], meta, queries)
            encoding = write_label_images(one, folder, [stem])
            document = coco_panoptic_document(one, [stem])
            images += document["images"]
            annotations += document["annotations"]
            if index in chosen:
                sample.append(frame)
                sample_names.append(name)
    finally:
        ply.close()
    meta.num_points = ply.count
    meta.notes += closing_notes() if closing_notes else []
    document.update(images=images, annotations=annotations)
    write_json(folder / "panoptic.json", document)
    np.savez(folder / QUERIES_NAME, **queries)
    if not options.keep_frames:
        shutil.rmtree(folder / FRAMES_DIR)
    return _write_sample(folder, meta, queries, sample, sample_names, encoding)


def _write_sample(
    folder: Path, meta: StreamMeta, queries: dict, frames: list[StreamFrame], names: list[str], encoding: str
) -> Prediction:
    """predictions.npz, viewer, GLB, COLMAP of the sample frames; segments.json of the stream."""
    sample = frames_prediction(frames, names, meta, queries)
    del frames
    sample.notes.append(
        f"streamed {meta.num_frames} frames; this file holds {sample.num_frames} of them, evenly spaced"
    )
    scratch = folder / ".sample"
    written = write_outputs(sample, scratch, ExportOptions(label_images=False))
    try:
        for name in (*SUBSAMPLE_OUTPUTS, NPZ_NAME):
            if (written / name).exists():
                shutil.move(str(written / name), folder / name)
        boxes = json.loads((written / "segments.json").read_text())["segments"]
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    by_id = {s["id"]: s for s in boxes}
    segments = []
    for segment in sample.segments:
        box = by_id.get(segment.id, {})
        segments.append(dataclasses.replace(segment, box_min=box.get("box_min"), box_max=box.get("box_max")))
    write_json(
        folder / "segments.json",
        segments_document(sample, segments, meta.min_confidence, encoding)
        | {"boxes_from": f"{sample.num_frames} evenly spaced frames of {meta.num_frames}"},
    )
    return sample
