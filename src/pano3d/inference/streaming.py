"""Flat-memory prediction of long sequences: `predict_stream_to_folder(model, frames, out_dir)`.

Hops (docs/architecture.md, "Data flow of predict --stream"), all inside ONE temporary folder next
to OUT that is renamed onto OUT at the very end (`pano3d.utils.atomic.atomic_dir`): an interrupted
run leaves the previous OUT or nothing.
1. `runner_for(model, options.predict)`: the model kind's runner (Pano3D online or PanSt3R; the
   all-to-all backbone does not stream). Keyframes (`runner.keyframes`) are read from the source
   by index, or from `frames.frames_at` (a video: one extra decoding pass), or given as images.
2. The keyframe pass (`runner.update`); then the frames are read `render_chunk` at a time,
   rendered (`runner.render`), post-processed by the one chunk post-processor
   (`inference.chunks.chunk_geometry`), cleaned of non-finite pixels (`inference.cleanup`) and
   segmented by the kind's stream segmenter; every frame goes to OUT/frames/<name>.npz
   (`pano3d.export.stream_outputs.StreamFrame`) and its arrays are dropped: the resident memory
   does not grow with the number of frames.
3. Passes over the frame files: the segmenter's extra passes (PanSt3R's official post-processing
   over the whole sequence), and the gathering of the scene sphere (`cleanup.SphereSample`, the
   same point sample as `predict`).
   With `--refine` (`PredictOptions.refine`), the keyframes' cameras are refined and every frame
   file moved by its nearest refined keyframe's correction (`inference.stream_refine`) first.
4. The finishing pass (`pano3d.export.stream_outputs.finish_stream_folder`): far points dropped,
   final labels, PLY, label images, and the exports of a bounded sample of frames.
5. meta.json, with the whole run's time and peak memory; then the rename.

Frames: any iterable of (H, W, 3) uint8 arrays or (name, array) pairs (`FrameFiles`,
`stream_sources.VideoFrames`, a generator). Every frame is resized whole (centre-cropped first
with `crop`) to the runner's working size.
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pano3d.backbones.online.loop import batched
from pano3d.errors import UserError
from pano3d.export.stream_outputs import (
    FRAMES_DIR,
    META_NAME,
    FinishOptions,
    StreamFrame,
    StreamMeta,
    finish_stream_folder,
    frame_path,
)
from pano3d.export.writer import OUTPUT_NAMES
from pano3d.inference.chunks import chunk_geometry, replaced_note
from pano3d.inference.cleanup import (
    SphereSample,
    check_some_finite,
    drop_non_finite,
    far_mask,
    far_note,
    non_finite_note,
    usable,
)
from pano3d.inference.inputs import load_image
from pano3d.inference.options import StreamOptions, camera_source, postprocess_for
from pano3d.inference.resize import fit_frame, resize_notes
from pano3d.inference.runner import Runner
from pano3d.inference.runners import runner_for
from pano3d.inference.stream_refine import match_stream, refine_stream
from pano3d.prediction import NPZ_NAME, Prediction
from pano3d.refine import check_refinable
from pano3d.utils.atomic import atomic_dir, check_replaceable_dir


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

    def frames_at(self, indices: list[int]) -> list[tuple[str, np.ndarray]]:
        return [self[i] for i in indices]


@dataclass
class StreamSummary:
    """What a streamed run did (the CLI prints it): meta (as written to meta.json) and the sample
    `Prediction` (predictions.npz)."""

    out_dir: Path
    meta: StreamMeta
    sample: Prediction

    @property
    def num_frames(self) -> int:
        return self.meta.num_frames


def current_rss_mb() -> float:
    """Resident set size now (MiB), from /proc (Linux); falls back to the peak elsewhere."""
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """The process's peak resident set size so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _named(item, index: int) -> tuple[str, np.ndarray]:
    if isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str):
        return item[0], np.asarray(item[1])
    return f"{index:06d}", np.asarray(item)


def _keyframe_items(runner: Runner, frames, keyframe_frames) -> tuple[list[int] | None, list]:
    """(keyframe numbers or None when given as images, [(name, image)])."""
    if keyframe_frames is not None:
        return None, [_named(item, i) for i, item in enumerate(keyframe_frames)]
    if not hasattr(frames, "__len__"):
        raise UserError("frames is a plain iterator: pass keyframe_frames (the keyframe images)")
    total = len(frames)
    if total == 0:
        raise UserError("no frames to predict on")
    numbers = runner.keyframes(total)
    if hasattr(frames, "frames_at"):
        return numbers, [_named(item, i) for i, item in zip(numbers, frames.frames_at(numbers))]
    if not hasattr(frames, "__getitem__"):
        raise UserError("frames is a plain iterator: pass keyframe_frames (the keyframe images)")
    return numbers, [_named(frames[i], i) for i in numbers]


def _fitted(
    frames: Iterable, size: tuple[int, int], crop: bool, seen: list
) -> Iterator[tuple[int, str, np.ndarray]]:
    """(frame number, name, frame fitted to `size`), read lazily; repeated names get the index;
    `seen` collects each input's (H, W) for the resize note."""
    used: set[str] = set()
    for index, item in enumerate(frames):
        name, image = _named(item, index)
        if name in used:
            name = f"{name}_{index:06d}"
        used.add(name)
        seen.append(image.shape[:2])
        yield index, name, fit_frame(image, size, crop)[0]


def predict_stream_to_folder(
    model,
    frames: Iterable,
    out_dir: str | Path,
    options: StreamOptions | None = None,
    keyframe_frames: Sequence | None = None,
) -> StreamSummary:
    """Run `model` over `frames` and write the stream folder OUT (module doc) under one rename.

    frames: iterable of (H, W, 3) uint8 arrays or (name, array) pairs; keyframes are read from it
      by index (a sequence), through `frames_at` (e.g. a video), or given as `keyframe_frames`.
    """
    start = time.perf_counter()
    options = options or StreamOptions()
    options.validate()
    predict = options.predict
    runner = runner_for(model, predict)
    if not runner.streams:
        raise UserError("--stream needs a model with the online backbone (this one is all-to-all)")
    config = postprocess_for(predict, runner.recommended_min_confidence, runner.geometry_only)
    out_dir = Path(out_dir)
    check_replaceable_dir(  # before any work
        out_dir,
        (NPZ_NAME, META_NAME),
        "a 'pano3d predict' output",
        ours=OUTPUT_NAMES,
        overwrite=options.overwrite,
    )
    keyframes, key_items = _keyframe_items(runner, frames, keyframe_frames)
    if not key_items:
        raise UserError("no keyframes to predict on")
    if predict.refine:  # one keyframe, bad options, a matcher not installed: before any work
        if keyframes is not None and len(key_items) < 2:
            raise UserError(
                "--stream --refine refines the keyframes: it needs at least two (raise --keyframes)"
            )
        check_refinable(2, predict.refine_options)
    size = runner.target_size(*key_items[0][1].shape[:2])
    with atomic_dir(out_dir) as tmp:
        (tmp / FRAMES_DIR).mkdir()
        with runner.running(size, predict.render_chunk) as precision:
            key_images = np.stack([fit_frame(image, size, predict.crop)[0] for _, image in key_items])
            state = runner.update(key_images, keyframes)
            num_keyframes = len(key_images)
            del key_items, key_images
            segmenter = runner.stream_segmenter(state, size, config)
            seen: list = []
            names: list[str] = []
            sphere = SphereSample()
            dropped = replaced = 0
            trace: list[tuple[int, float]] = []
            for batch in batched(_fitted(frames, size, predict.crop, seen), predict.render_chunk):
                numbers = [number for number, _, _ in batch]
                images = np.stack([image for _, _, image in batch])
                geometry = chunk_geometry(runner.render(images, numbers, state))
                clean = drop_non_finite(geometry.points, geometry.confidence, geometry.depth)
                dropped, replaced = dropped + clean.dropped, replaced + geometry.replaced
                semantic, instance = segmenter.chunk(geometry.mask_logits, size)
                masks = geometry.mask_logits.to(runner.mask_dtype).cpu().numpy()
                for i, (_, name, image) in enumerate(batch):
                    StreamFrame(
                        image, clean.points[i], clean.confidence[i], clean.depth[i], semantic[i], instance[i],
                        geometry.camera_poses[i], geometry.intrinsics[i], masks[:, i],
                    ).save(frame_path(tmp, name), options.compress_npz)  # fmt: skip
                    sphere.count(clean.confidence[i])
                    names.append(name)
                del geometry, clean, masks, images, batch
                trace.append((len(names), current_rss_mb()))
                if options.on_chunk:
                    options.on_chunk(*trace[-1])
        if not names:
            raise UserError("no frames to predict on")
        check_some_finite(dropped, len(names) * size[0] * size[1])
        segmenter.end_stream()
        while segmenter.needs_pass():  # the segmenter's passes over the whole sequence
            for name in names:
                segmenter.observe(StreamFrame.load_key(frame_path(tmp, name), "mask_logits"), size)
            segmenter.end_pass()

        far_count = 0
        notes = list(getattr(frames, "notes", []))
        notes += resize_notes(seen, size, predict.crop)
        notes += precision.notes + [f"precision {precision.name} on {runner.device}"]
        notes.append(runner.keyframe_note(num_keyframes, len(names)))
        if replaced:
            notes.append(replaced_note(replaced))
        if dropped:
            notes.append(non_finite_note(dropped))
        meta = StreamMeta(
            num_frames=len(names),
            frame_names=names,
            keyframes=keyframes,
            size=list(size),
            precision=precision.name,
            precision_notes=list(precision.notes),
            class_names=list(runner.class_names),
            is_thing=[bool(t) for t in runner.is_thing],
            instance_ids=segmenter.instance_rule,
            num_queries=int(state.class_logits.shape[0]),
            min_confidence=float(config.min_confidence),
            text_encoder=runner.text_encoder,
            text_template=runner.text_template,
            notes=notes,
            instances=segmenter.instances(),
            rss_mb_after_chunk=trace,
        )
        if camera_source(predict, runner) == "matches":  # the keyframes' cameras from matches, frames moved
            match_stream(tmp, meta, state.query_arrays, options.compress_npz)
        if predict.refine:  # the keyframes' cameras refined, every frame file moved by them
            refine_stream(tmp, meta, state.query_arrays, frames, predict, options.compress_npz)
        for name in names:
            path = frame_path(tmp, name)
            sphere.gather(StreamFrame.load_key(path, "points"), StreamFrame.load_key(path, "confidence"))
        centre_radius = sphere.sphere()

        def finish(_: int, frame: StreamFrame) -> StreamFrame:
            nonlocal far_count
            far = far_mask(frame.points, usable(frame.confidence), centre_radius)
            if far.any():
                frame.confidence = np.where(far, np.float32(0), frame.confidence)
                far_count += int(far.sum())
            frame.semantic, frame.instance = segmenter.labels(frame, size)
            return frame

        finish_options = FinishOptions(
            options.max_sample_frames, options.frame_point_budget, options.write_npz, options.compress_npz
        )
        closing = lambda: [far_note(far_count)] if far_count else []  # noqa: E731  (known after the pass)
        sample = finish_stream_folder(tmp, meta, state.query_arrays, finish, finish_options, closing)
        meta.seconds = time.perf_counter() - start
        meta.frames_per_second = len(names) / meta.seconds
        meta.peak_rss_mb = peak_rss_mb()
        meta.write(tmp)
    return StreamSummary(out_dir, meta, sample)
