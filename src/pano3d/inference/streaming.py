"""Flat-memory online prediction: frames come from an iterator, results go to disk chunk by chunk.

`stream_predict(model, frames, out_dir)` runs a `Pano3D` model with the online backbone:

1. Keyframes (linspace over the frame count, or given explicitly) go through one `model.update`
   pass. That pass fixes the geometric memory, the carried query state and the class decision of
   every query (its update-phase class logits), so later chunks never need each other.
2. The frames are then read from the iterator `chunk` at a time, rendered against the frozen
   memory, post-processed on their own (`segment_queries` with the update-phase class logits) and
   written out:
     OUT/frames/<name>.npz  image (H, W, 3) uint8, points (H, W, 3) f4, confidence (H, W) f4,
                            semantic (H, W) i4 (-1 none), instance (H, W) i4 (0 none),
                            camera_pose (4, 4) f4 camera-to-world, intrinsics (3, 3) f4
     OUT/points.ply         binary PLY (the `pano3d.export.ply` vertex layout) of every point with
                            confidence >= min_confidence, appended through one file handle; the
                            vertex count is patched into the header at the end
     OUT/meta.json          frame names, keyframes, classes, instances, timings, peak RSS
   Then the frame's arrays are dropped, so the resident memory does not grow with the number of
   frames (only the per-frame summaries in meta.json, a few hundred bytes each, are kept).
3. Everything is written inside a temporary folder next to OUT that is renamed onto OUT at the end
   (`pano3d.utils.atomic.atomic_dir`): a crash leaves either the old OUT or nothing.

Instance ids are consistent across chunks because they come from query identities, not from
per-chunk segment numbering: a pixel won by thing query k gets id k + 1; pixels of a stuff class c
(all stuff queries of c merged, as in Mask2Former) get id K + 1 + c, with K the number of queries.
Per chunk, the panoptic filters (mask threshold, overlap filter) run on that chunk's masks.

Frames: any iterable of (H, W, 3) uint8 arrays or of (name, array) pairs, e.g. `FrameFiles` (decodes
one file at a time) or a generator. Keyframes are taken from it by index when it supports
`__getitem__` and `__len__`; for a plain iterator pass `keyframe_frames` (the keyframe images
themselves). Every frame is resized whole (centre-cropped first with `crop`) to the backbone's
working size (`pano3d.inference.resize`).
"""

from __future__ import annotations

import json
import os
import resource
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pano3d.backbones.online.keyframes import linspace_keyframes
from pano3d.backbones.online.loop import batched, run_online_loop
from pano3d.errors import UserError
from pano3d.export.ply import VERTEX_DTYPE, ply_header
from pano3d.geometry.lifting import reconcile_points
from pano3d.inference.inputs import load_image
from pano3d.inference.online import KeyframeState, render_chunk, update_keyframes
from pano3d.inference.postprocess import PostprocessConfig, segment_queries
from pano3d.inference.predictor import (
    PredictOptions,
    cameras_from_geometry,
    postprocess_for,
    resolve_run_precision,
)
from pano3d.inference.resize import fit_frame, online_target_size
from pano3d.utils.atomic import atomic_dir

_COUNT_WIDTH = 12  # the vertex count is written zero-padded to this width, then patched in place


def ply_stream_header(num_points: int) -> bytes:
    """PLY header with a fixed-width (zero-padded) vertex count, so it can be rewritten in place."""
    return ply_header(num_points, count_width=_COUNT_WIDTH, comment="written by pano3d (streaming)")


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


class FrameFiles:
    """Image files decoded lazily, one per `__getitem__` / iteration step -> (name, (H, W, 3) uint8)."""

    def __init__(self, paths: Sequence[str | Path]) -> None:
        self.paths = [Path(p) for p in paths]

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> tuple[str, np.ndarray]:
        path = self.paths[index]
        return path.stem, load_image(path)

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        return (self[i] for i in range(len(self)))


@dataclass
class StreamingOptions:
    """keyframes: how many linspace keyframes feed the update pass (ignored with keyframe_indices).
    chunk: frames rendered per `model.render` call. resolution: long side of the online backbone
    (None: the model's own). precision: 'auto' | 'bf16' | 'fp32' | 'int8'. write_npz / write_ply: outputs."""

    keyframes: int = 20
    keyframe_indices: list[int] | None = None
    chunk: int = 8
    resolution: int | None = None
    precision: str = "fp32"
    device: str = "cpu"
    write_npz: bool = True
    write_ply: bool = True
    compress_npz: bool = False
    crop: bool = False  # centre-crop instead of resizing every frame whole (`inference.resize`)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    on_chunk: Callable[[int, int], None] | None = None  # called with (frames done, rss MiB)

    @classmethod
    def from_predict_options(cls, options: PredictOptions, **overrides) -> StreamingOptions:
        """The streaming run of the same settings as a whole-sequence `PredictOptions`."""
        shared = {
            "keyframes": options.keyframes,
            "chunk": options.render_chunk,
            "resolution": options.resolution,
            "precision": options.precision,
            "device": options.device,
            "postprocess": options.postprocess,
            "crop": options.crop,
        }
        return cls(**{**shared, **overrides})


@dataclass
class StreamingSummary:
    out_dir: Path
    num_frames: int
    keyframes: list[int]
    num_points: int
    size: tuple[int, int]
    seconds: float
    peak_rss_mb: float
    rss_mb_after_chunk: list[tuple[int, float]]


def current_rss_mb() -> float:
    """Resident set size now (MiB), from /proc (Linux); falls back to the peak elsewhere."""
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _named(item, index: int) -> tuple[str, np.ndarray]:
    if isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str):
        return item[0], np.asarray(item[1])
    return f"{index:06d}", np.asarray(item)


def _to_tensor(images: list[np.ndarray], device: torch.device) -> torch.Tensor:
    array = np.stack(images)
    return torch.from_numpy(array).to(device).permute(0, 3, 1, 2).float().div_(255.0)[None]


def _instance_ids(result, num_queries: int) -> np.ndarray:
    """Per-chunk segment ids -> query-based ids (thing query k: k + 1; stuff class c: K + 1 + c)."""
    lookup = np.zeros(len(result.segments) + 1, np.int32)
    for segment in result.segments:
        if segment.is_thing:
            lookup[segment.id] = segment.query_indices[0] + 1
        else:
            lookup[segment.id] = num_queries + 1 + segment.class_id
    return lookup[result.instance]


def stream_predict(
    model,
    frames: Iterable,
    out_dir: str | Path,
    options: StreamingOptions | None = None,
    keyframe_frames: Sequence | None = None,
) -> StreamingSummary:
    """Run `model` (a `Pano3D` with the online backbone) over `frames` and write OUT incrementally.

    frames: iterable of (H, W, 3) uint8 arrays or (name, array) pairs. Keyframes are read by index
      from it when it is a sequence (`__len__` + `__getitem__`); otherwise give them as
      `keyframe_frames` (those images are then rendered again in stream order like every frame).
    Returns a `StreamingSummary`; see the module doc for the files.
    """
    options = options or StreamingOptions()
    if options.chunk < 1:
        raise UserError(f"chunk must be >= 1, got {options.chunk}")
    if model.config.backbone != "online":
        raise UserError("streaming prediction needs a model with the online backbone")
    start = time.perf_counter()
    device = torch.device(options.device)
    model = model.eval().to(device)
    config = postprocess_for(options, model)
    class_names = list(model.class_names)
    is_thing = np.asarray(model.thing_classes, bool)

    # ------------------------------------------------------------ keyframes
    if keyframe_frames is not None:
        key_items = [_named(item, i) for i, item in enumerate(keyframe_frames)]
        keyframes = list(range(len(key_items)))
    else:
        if not (hasattr(frames, "__len__") and hasattr(frames, "__getitem__")):
            raise UserError("frames is a plain iterator: pass keyframe_frames (the keyframe images)")
        num = len(frames)
        if num == 0:
            raise UserError("no frames to predict on")
        keyframes = options.keyframe_indices or linspace_keyframes(num, options.keyframes)
        key_items = [_named(frames[i], i) for i in keyframes]
    if not key_items:
        raise UserError("no keyframes to predict on")
    first = key_items[0][1]
    resolution = options.resolution or model.default_resolution
    size = online_target_size(first.shape[0], first.shape[1], resolution, model.patch_size, options.crop)
    grid = (size[0] // model.patch_size, size[1] // model.patch_size)
    precision = resolve_run_precision(model, options.precision, device, grid, options.chunk)

    with precision.applied(model):
        def update(items: list[tuple[str, np.ndarray]], _) -> KeyframeState:
            key_tensor = _to_tensor([fit_frame(img, size, options.crop)[0] for _, img in items], device)
            return update_keyframes(model, key_tensor, precision.autocast)

        out_dir = Path(out_dir)
        names: list[str] = []
        rss_trace: list[tuple[int, float]] = []
        with atomic_dir(out_dir) as tmp:
            frames_dir = tmp / "frames"
            frames_dir.mkdir()
            ply = PlyAppender(tmp / "points.ply") if options.write_ply else None
            sink = _ChunkSink(
                model, class_names, is_thing, config, precision, device, frames_dir, ply, options
            )
            try:
                # keyframes (the update pass, now), then the stream (rendered chunk by chunk as it is read)
                with torch.inference_mode():
                    chunks = batched(_fitted_frames(frames, size, options.crop), options.chunk)
                    state, rendered = run_online_loop([key_items], chunks, update, sink.write)
                del key_items
                num_queries = state.class_logits.shape[0]
                query_arrays = {"query_class_logits": state.class_logits.cpu().numpy()}  # `pano3d query`
                if state.query_embeddings is not None and model.logit_scale is not None:
                    query_arrays["query_embeddings"] = state.query_embeddings.cpu().numpy()
                    query_arrays["logit_scale"] = np.float32(model.logit_scale)
                for chunk_names in rendered:
                    names.extend(chunk_names)
                    rss_trace.append((len(names), current_rss_mb()))
                    if options.on_chunk:
                        options.on_chunk(len(names), rss_trace[-1][1])
            finally:
                if ply is not None:
                    ply.close()
            if not names:
                raise UserError("no frames to predict on")
            seconds = time.perf_counter() - start
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            meta = {
                "num_frames": len(names),
                "frame_names": names,
                "keyframes": keyframes,
                "size": list(size),
                "precision": precision.name,
                "precision_notes": precision.notes,
                "class_names": class_names,
                "is_thing": is_thing.tolist(),
                "instance_ids": "thing query k -> k + 1; stuff class c -> num_queries + 1 + c; 0 none",
                "num_queries": num_queries,
                "instances": [sink.instances[k] for k in sorted(sink.instances)],
                "num_points": ply.count if ply is not None else None,
                "seconds": seconds,
                "peak_rss_mb": peak,
                "rss_mb_after_chunk": rss_trace,
            }
            (tmp / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
            np.savez(tmp / "queries.npz", **query_arrays)
        return StreamingSummary(
            out_dir,
            len(names),
            keyframes,
            ply.count if ply is not None else 0,
            size,
            seconds,
            peak,
            rss_trace,
        )


def _fitted_frames(frames: Iterable, size: tuple[int, int], crop: bool) -> Iterator[tuple[str, np.ndarray]]:
    """(name, frame fitted to `size`) per item of `frames`, read lazily; repeated names get the index."""
    used: set[str] = set()
    for index, item in enumerate(frames):
        name, image = _named(item, index)
        if name in used:
            name = f"{name}_{index:06d}"
        used.add(name)
        yield name, fit_frame(image, size, crop)[0]


@dataclass
class _ChunkSink:
    """What every chunk is rendered with and written to; `instances` gathers the per-instance summary."""

    model: object
    class_names: list[str]
    is_thing: np.ndarray
    config: PostprocessConfig
    precision: object
    device: torch.device
    frames_dir: Path
    ply: PlyAppender | None
    options: StreamingOptions
    instances: dict[int, dict] = field(default_factory=dict)

    def write(self, batch: list[tuple[str, np.ndarray]], state: KeyframeState) -> list[str]:
        """Render, post-process and write one chunk; returns its frame names."""
        _process_chunk(batch, state, self)
        return [name for name, _ in batch]


def _process_chunk(batch: list[tuple[str, np.ndarray]], state: KeyframeState, sink: _ChunkSink) -> None:
    """Render, post-process and write one chunk of (name, (H, W, 3) uint8) frames."""
    model, config, options, ply = sink.model, sink.config, sink.options, sink.ply
    class_logits = state.class_logits.cpu()
    num_queries = class_logits.shape[0]
    images = np.stack([img for _, img in batch])
    height, width = images.shape[1:3]
    with torch.inference_mode():
        out = render_chunk(model, _to_tensor(list(images), sink.device), state, sink.precision.autocast)
        points, local_points, conf = out.points, out.local_points, out.conf
        intrinsics, poses = cameras_from_geometry(local_points, points, conf)
        points, _ = reconcile_points(local_points, points, poses)
        mask_logits = out.mask_logits.float().cpu()
        depth_np = local_points[..., 2].cpu().numpy()
        del out, local_points
        result = segment_queries(
            class_logits, mask_logits, (height, width), sink.class_names, sink.is_thing, config
        )
    instance = _instance_ids(result, num_queries)
    points_np = points.cpu().numpy()
    conf_np = conf.cpu().numpy()
    poses_np, intrinsics_np = poses.cpu().float().numpy(), intrinsics.cpu().float().numpy()
    segment_class = {}
    for segment in result.segments:
        for q in segment.query_indices if segment.is_thing else [None]:
            key = q + 1 if q is not None else num_queries + 1 + segment.class_id
            segment_class[key] = segment
    for i, (name, _) in enumerate(batch):
        if options.write_npz:
            save = np.savez_compressed if options.compress_npz else np.savez
            save(
                sink.frames_dir / f"{name}.npz",
                image=images[i],
                points=points_np[i],
                confidence=conf_np[i],
                depth=depth_np[i],
                semantic=result.semantic[i],
                instance=instance[i],
                camera_pose=poses_np[i],
                intrinsics=intrinsics_np[i],
                mask_logits=mask_logits[:, i].to(torch.float16).numpy(),  # (K, h, w)
            )
        valid = conf_np[i] >= config.min_confidence
        if ply is not None:  # the panoptic labelling: each point's segment class (-1: none)
            panoptic = np.array([-1] + [segment_class[k].class_id if k in segment_class else -1
                                        for k in range(1, int(instance.max(initial=0)) + 1)], np.int32)
            ply.append(
                points_np[i][valid], images[i][valid], conf_np[i][valid],
                panoptic[instance[i][valid]], instance[i][valid],
            )  # fmt: skip
        ids, counts = np.unique(instance[i][valid], return_counts=True)
        for inst, count in zip(ids.tolist(), counts.tolist()):
            if inst == 0:
                continue
            segment = segment_class.get(inst)
            entry = sink.instances.setdefault(
                inst,
                {
                    "id": inst,
                    "class_id": None if segment is None else segment.class_id,
                    "class_name": None if segment is None else segment.class_name,
                    "is_thing": None if segment is None else segment.is_thing,
                    "point_count": 0,
                    "frames": 0,
                    "max_score": 0.0,
                },
            )
            entry["point_count"] += count
            entry["frames"] += 1
            if segment is not None:
                entry["max_score"] = max(entry["max_score"], float(segment.score))
