"""`predict --stream --refine`: the keyframes' cameras refined at the end of the stream, every
streamed frame moved by its nearest refined keyframe's correction. Memory stays flat. The same
corrections carry a stream's cameras from matches (`match_stream`, before any refinement).

1. `refine_frame_numbers`: the frames refined are the keyframes of the stream (their frame
   numbers; evenly spaced frames where the keyframes were given as images), at most `cap` of
   them (evenly thinned), so the refinement's cost and memory are bounded whatever the length.
2. `refine_stream_keyframes`: those frames are read back from the frame files into one
   `Prediction` and refined (`pano3d.refine.refine_prediction`) on their input frames at full size,
   read again from the source where it can (image files, a video: one more decoding pass; a plain
   iterator: the working-size images of the frame files). A refinement that fails keeps every
   frame as it is (the report says why).
3. `KeyframeCorrections`: for each registered keyframe k, the similarity C_k = P'_k S_k P_k^-1
   (its refined camera-to-world P'_k after its model pose P_k, S_k its depth fit: the refined
   depth = a_k d + b_k) and its focal ratio. `correct_frame` applies the nearest registered
   keyframe's (by frame number) to one frame: pose C_k P_j, focal x the ratio, depth a_k d + b_k,
   points re-lifted on the corrected camera (`pano3d.refine.relift`, so labels stay pixel-aligned);
   a registered keyframe itself gets exactly its refined camera and points.
4. `apply_corrections`: one pass over the frame files, one frame at a time, rewriting each (the
   finishing pass then writes the PLY, label images and the sample exports from them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pano3d.errors import UserError
from pano3d.export.stream_outputs import StreamFrame, StreamMeta, frame_path, frames_prediction
from pano3d.inference.match_cameras import with_match_cameras
from pano3d.refine import RefineOptions, RefineReport, refine_prediction
from pano3d.refine.relift import relift

DEFAULT_CAP = 24  # refined frames at most (the default --keyframes is 20)


def refine_frame_numbers(keyframes: list[int] | None, count: int, cap: int = DEFAULT_CAP) -> list[int]:
    """The frame numbers to refine (module doc, step 1), sorted."""
    numbers = (
        sorted({k for k in keyframes if 0 <= k < count}) if keyframes is not None else list(range(count))
    )
    if len(numbers) > cap:
        numbers = [numbers[i] for i in np.linspace(0, len(numbers) - 1, cap).round().astype(int)]
    return numbers


def input_frames(source, numbers: list[int]) -> list[np.ndarray] | None:
    """The source's frames at `numbers` at their decoded size, or None where it cannot be re-read."""
    try:
        if hasattr(source, "frames_at"):
            items = source.frames_at(numbers)
        elif hasattr(source, "__getitem__") and hasattr(source, "__len__"):
            items = [source[i] for i in numbers]
        else:
            return None
    except (OSError, ValueError, UserError):
        return None
    images = [np.asarray(item[1] if isinstance(item, tuple) else item) for item in items]
    return images if len(images) == len(numbers) else None


@dataclass
class KeyframeCorrections:
    """The registered keyframes: numbers (K,) their frame numbers; model_poses, refined_poses
    (K, 4, 4) camera-to-world P_k and P'_k; depth_scale, depth_shift (K,) a_k, b_k; focal_ratio
    (K,) refined / model focal; refined: {frame number: (pose, intrinsics, points, depth)}."""

    numbers: np.ndarray
    model_poses: np.ndarray
    refined_poses: np.ndarray
    depth_scale: np.ndarray
    depth_shift: np.ndarray
    focal_ratio: np.ndarray
    refined: dict

    def nearest(self, number: int) -> int:
        """Index of the registered keyframe nearest to frame `number` (ties: the earlier)."""
        return int(np.argmin(np.abs(self.numbers - number)))

    def pose(self, k: int, pose: np.ndarray) -> np.ndarray:
        """C_k applied to a camera-to-world pose (4, 4): its rotation turns like keyframe k's, its
        centre keeps its keyframe-camera coordinates, scaled by a_k."""
        P, Q = self.model_poses[k], self.refined_poses[k]
        local = P[:3, :3].T @ (pose[:3, 3] - P[:3, 3])
        out = np.eye(4)
        out[:3, :3] = Q[:3, :3] @ P[:3, :3].T @ pose[:3, :3]
        out[:3, 3] = Q[:3, :3] @ (self.depth_scale[k] * local) + Q[:3, 3]
        return out


def depth_fit(model_depth: np.ndarray, refined_depth: np.ndarray) -> tuple[float, float]:
    """(a, b) with refined = a * model + b over the pixels with depth (exact: `relift` made it so)."""
    has = (model_depth > 0) & np.isfinite(model_depth) & np.isfinite(refined_depth)
    if has.sum() < 2:
        return 1.0, 0.0
    A = np.stack([model_depth[has], np.ones(int(has.sum()))], axis=1).astype(np.float64)
    a, b = np.linalg.lstsq(A, refined_depth[has].astype(np.float64), rcond=None)[0]
    return float(a), float(b)


def keyframe_corrections(
    model, refined, numbers: list[int], unregistered: list[str]
) -> KeyframeCorrections:
    """Step 3 of the module doc from the keyframes' model and refined predictions (the frames named
    in `unregistered` get no correction of their own)."""
    keep = [k for k, name in enumerate(model.frame_names) if name not in unregistered]
    fits = np.array([depth_fit(model.depth[k], refined.depth[k]) for k in keep]).reshape(-1, 2)
    return KeyframeCorrections(
        numbers=np.array([numbers[k] for k in keep]),
        model_poses=model.camera_poses[keep].astype(np.float64),
        refined_poses=refined.camera_poses[keep].astype(np.float64),
        depth_scale=fits[:, 0],
        depth_shift=fits[:, 1],
        focal_ratio=(refined.intrinsics[keep, 0, 0] / model.intrinsics[keep, 0, 0]).astype(np.float64),
        refined={
            numbers[k]: (refined.camera_poses[k], refined.intrinsics[k], refined.points[k], refined.depth[k])
            for k in keep
        },
    )


def correct_frame(frame: StreamFrame, number: int, corrections: KeyframeCorrections) -> StreamFrame:
    """The frame on its nearest registered keyframe's correction (module doc, step 3)."""
    if number in corrections.refined:
        pose, intrinsics, points, depth = corrections.refined[number]
    else:
        k = corrections.nearest(number)
        pose = corrections.pose(k, np.asarray(frame.camera_pose, np.float64))
        intrinsics = np.asarray(frame.intrinsics, np.float64).copy()
        intrinsics[:2, :2] *= corrections.focal_ratio[k]
        relifted, depth = relift(
            frame.depth[None], frame.points[None], pose[None], intrinsics[None], np.ones(1, bool),
            corrections.depth_scale[k : k + 1], corrections.depth_shift[k : k + 1],
        )  # fmt: skip
        points, depth = relifted[0], depth[0]
    frame.camera_pose, frame.intrinsics = np.asarray(pose, np.float32), np.asarray(intrinsics, np.float32)
    frame.points, frame.depth = np.asarray(points, np.float32), np.asarray(depth, np.float32)
    return frame


def refine_stream_keyframes(
    folder: Path,
    meta: StreamMeta,
    queries: dict,
    source,
    options: RefineOptions | None,
    crop: bool,
    cap: int = DEFAULT_CAP,
) -> tuple[RefineReport, KeyframeCorrections | None]:
    """Steps 1-3 (module doc): the report, and the corrections (None where the cameras are kept)."""
    numbers, model = keyframes_prediction(folder, meta, queries, cap)
    originals = None if crop else input_frames(source, numbers)
    try:
        refined, report = refine_prediction(model, options, originals)
    except UserError as exc:  # e.g. no overlap: the stream's work is kept, the console says why
        report = RefineReport(status="kept", reason=str(exc).removeprefix("--refine: "), frames=len(numbers))
        return report, None
    if not report.refined:
        return report, None
    return report, keyframe_corrections(model, refined, numbers, report.unregistered)


def keyframes_prediction(folder: Path, meta: StreamMeta, queries: dict, cap: int = DEFAULT_CAP):
    """(frame numbers, `Prediction`) of the frames to correct (step 1), read back from the frame
    files; their labels are left out (the cameras do not need them; instance counts come later)."""
    numbers = refine_frame_numbers(meta.keyframes, meta.num_frames, cap)
    names = [meta.frame_names[i] for i in numbers]
    keyframes = [StreamFrame.load(frame_path(folder, n)) for n in names]
    for frame in keyframes:
        frame.instance = np.zeros_like(frame.instance)
    return numbers, frames_prediction(keyframes, names, meta, queries)


def match_stream(folder: Path, meta: StreamMeta, queries: dict, compress: bool) -> bool:
    """`cameras="matches"` for a stream: the keyframes' cameras solved from matches
    (`pano3d.inference.match_cameras`) and every frame file moved by its nearest keyframe's
    correction, as `--refine` does (steps 1, 3 and 4); the outcome goes to meta's notes. Returns
    whether the frames moved (False where the model's cameras are kept)."""
    numbers, model = keyframes_prediction(folder, meta, queries)
    solved = with_match_cameras(model)
    meta.notes.append(solved.notes[-1])
    if solved.camera_poses is model.camera_poses or np.array_equal(solved.camera_poses, model.camera_poses):
        return False
    apply_corrections(folder, meta, keyframe_corrections(model, solved, numbers, []), compress)
    meta.notes.append(
        f"cameras: the {meta.num_frames} streamed frames moved by their nearest keyframe's cameras "
        "from matches"
    )
    return True


def apply_corrections(
    folder: Path, meta: StreamMeta, corrections: KeyframeCorrections, compress: bool
) -> None:
    """Step 4: every frame file rewritten on its correction, one at a time."""
    for number, name in enumerate(meta.frame_names):
        path = frame_path(folder, name)
        correct_frame(StreamFrame.load(path), number, corrections).save(path, compress)


def refine_stream(
    folder: Path, meta: StreamMeta, queries: dict, source, predict, compress: bool
) -> RefineReport:
    """Steps 1-4 (module doc) for a stream's `PredictOptions` `predict`; the outcome goes to
    meta's notes and `refinement` (predictions.npz's `refinement_json`)."""
    report, corrections = refine_stream_keyframes(
        folder, meta, queries, source, predict.refine_options, predict.crop
    )
    meta.notes.append(report.summary())
    meta.refinement = report.to_dict()
    if corrections is not None:
        apply_corrections(folder, meta, corrections, compress)
        meta.notes.append(
            f"refine: the {meta.num_frames} streamed frames moved by their nearest registered "
            "keyframe's correction"
        )
    return report
