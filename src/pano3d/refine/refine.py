"""`refine_prediction`: real correspondences + bundle adjustment for any model's `Prediction`.

1. pairs from the model's co-visibility (`pairs`); keypoints and matches (`matching`), verified by
   a fundamental-matrix RANSAC (`verify`); tracks (`tracks`).
2. from the model's cameras: points triangulated on them, then robust bundle adjustment of poses,
   focal(s) and points, outliers (> max_error px) removed between rounds (`bundle`); this counts
   as failed where under `min_inlier_ratio` of the observations are inliers after it.
3. the cameras are also rebuilt from the matches alone by incremental mapping (`mapping`, from
   several focal priors; a two-view start where the mapper builds nothing) and adjusted the same
   way; that result is kept unless step 2 registers more frames and agrees with it (a bundle
   adjustment started far from the truth can settle on a consistent but wrong solution; the
   mapper's start does not depend on the model's poses). A frame counts as registered when it
   sees `min_track_points` inlier points and is tied to the largest group of frames by shared
   tracks (`connectivity`).
4. the result is Sim(3)-registered to the model's depth (`align`); frames that do not register
   keep the model's pose (listed as unregistered).
5. if the refined cameras do not lower the reprojection error of the same observations, the
   model's cameras are kept; else every view's depth is fitted to the points and re-lifted
   (`relift`), segment extents recomputed, and the measured tracks stored for the COLMAP export.

Errors in the refinement itself never escape: the unrefined prediction comes back with the reason.
One frame, or frames that the model says do not overlap, are a UserError (nothing to refine).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import replace

import numpy as np

from pano3d.errors import UserError
from pano3d.prediction import Prediction
from pano3d.prediction.segments import segment_geometry
from pano3d.prediction.sparse import SparseTracks
from pano3d.refine.align import apply_sim3, fit_to_model
from pano3d.refine.bundle import adjust, focal_of
from pano3d.refine.config import RefineOptions
from pano3d.refine.connectivity import registered_frames
from pano3d.refine.mapping import map_cameras
from pano3d.refine.matching import make_matcher, resolve_matcher
from pano3d.refine.pairs import covisibility, frame_depth, select_pairs
from pano3d.refine.relift import depth_fits, relift
from pano3d.refine.report import RefineReport
from pano3d.refine.sparse import (
    SparseScene,
    mean_error,
    observation_errors,
    rescale_intrinsics,
    rescale_pixels,
    rescale_scene,
    triangulate,
)
from pano3d.refine.tracks import Tracks, build_tracks
from pano3d.refine.verify import verified_matches

MIN_COVISIBILITY = 0.02  # below this for every pair, the model says the frames do not overlap
MIN_TRACKS = 20
AGREE_DEGREES = 5.0  # two solutions of the same frames agree within this relative rotation


class RefinementFailed(Exception):
    """The refinement could not improve the cameras (the reason is the message)."""


def check_refinable(num_frames: int, options: RefineOptions | None = None) -> None:
    """UserError for a request that cannot be refined whatever the images (one frame, a matcher
    that is not installed, bad options), before any model runs."""
    if num_frames < 2:
        raise UserError("--refine needs at least two overlapping frames (got one); drop --refine")
    options = options or RefineOptions()
    options.validate()
    resolve_matcher(options.matcher)


def refine_prediction(
    prediction: Prediction, options: RefineOptions | None = None, originals: list[np.ndarray] | None = None
) -> tuple[Prediction, RefineReport]:
    """The prediction on bundle-adjusted cameras, and what was done. See the module docstring.

    originals: the input frames (H0, W0, 3) uint8 the prediction was resized from whole (not
    cropped), in its order: features are found on them (at most `options.match_size` pixels on the
    long side) and mapped to the prediction's pixel grid; None = on `prediction.images`."""
    options = options or RefineOptions()
    options.validate()
    check_refinable(prediction.num_frames)
    start = time.perf_counter()
    report = RefineReport(frames=prediction.num_frames, matcher=resolve_matcher(options.matcher))
    try:
        with quiet_colmap():
            refined = _refine(prediction, options, report, originals)
        report.status = "refined"
    except RefinementFailed as exc:
        report.status, report.reason, refined = "kept", str(exc), prediction
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure inside the matcher or pycolmap keeps the model's cameras
        report.status, report.reason, refined = (
            "kept",
            f"refinement failed: {type(exc).__name__}: {exc}",
            prediction,
        )
    report.seconds = time.perf_counter() - start
    if not report.refined:
        report.registered, report.unregistered, report.error_after = 0, [], float("nan")
    out = replace(refined, notes=[*prediction.notes, report.summary()], refinement=report.to_dict())
    return out, report


@contextlib.contextmanager
def quiet_colmap():
    """COLMAP's log off for the duration (its mapper logs every step, and an error line for a
    mapping that registers nothing, which the refinement handles and reports itself)."""
    import pycolmap

    before = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 3
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = before


def _refine(prediction: Prediction, options: RefineOptions, report: RefineReport, originals) -> Prediction:
    num, height, width = prediction.confidence.shape
    depth = frame_depth(prediction.points, prediction.camera_poses, prediction.depth)
    valid = (prediction.confidence >= prediction.min_confidence) & (depth > 0)
    K0 = np.asarray(prediction.intrinsics, np.float64)
    P0 = np.asarray(prediction.camera_poses, np.float64)
    score = covisibility(prediction.points, valid, P0, K0)
    sym = np.minimum(score, score.T)
    np.fill_diagonal(sym, 0.0)
    if sym.max() < MIN_COVISIBILITY:
        raise UserError(
            "--refine: the model sees no overlap between any two frames (nothing to match); drop --refine "
            "or give overlapping photos"
        )
    pairs = select_pairs(score, options.pairs_per_frame, options.exhaustive_below)
    # the sparse steps run on the matching grid (the full-size frames' pixels, `grid` times the
    # prediction's), so their pixel thresholds are pixels of the photos; results come back after
    grid = matching_grid(width, originals, options.match_size)
    keypoints, pair_matches = match_frames(prediction.images, pairs, options, report, originals, grid)
    tracks = build_tracks(keypoints, pair_matches)
    report.tracks = tracks.num_tracks
    if tracks.num_tracks < MIN_TRACKS:
        raise RefinementFailed(f"too few feature tracks ({tracks.num_tracks}) between the frames")
    one_size = originals is None or len({tuple(o.shape[:2]) for o in originals}) == 1
    shared = options.camera == "shared" or (options.camera == "auto" and one_size)
    Kg = rescale_intrinsics(K0, grid)
    size = (round(width * grid), round(height * grid))
    mapped = map_cameras(
        keypoints, pair_matches, tracks, Kg, size, shared, options.max_error, options.min_track_points,
        options.seed,
    )  # fmt: skip
    if mapped is not None and mapped.registered.all():
        # the adjustment from the model's cameras could only be kept where it registers more
        # frames than the mapper: with every frame mapped it cannot, so it is not run
        scene, inliers, registered = mapped.scene, mapped.inliers, mapped.registered
        report.method = "incremental mapping"
        report.focal_prior = round(mapped.prior / grid, 3)
    else:
        start = SparseScene(Kg, P0, tracks, triangulate(tracks, P0, Kg), np.ones(num, bool))
        scene, inliers = adjust(start, *size, shared, options.max_error)
        report.method = "bundle adjustment"
        registered = registered_frames(scene, inliers, options.min_track_points)
        if inliers.mean() < options.min_inlier_ratio:
            registered[:] = False
        if mapped is not None and (
            mapped.registered.sum() >= registered.sum()
            or not rotations_agree(mapped.scene, scene, mapped.registered & registered)
        ):  # the adjustment from the model's cameras is kept only where it registers more frames and
            # agrees with the mapper's independent solution on the frames both register
            scene, inliers, registered = mapped.scene, mapped.inliers, mapped.registered
            report.method = "incremental mapping"
            report.focal_prior = round(mapped.prior / grid, 3)
    if registered.sum() < 2:
        raise RefinementFailed(f"fewer than two frames registered ({int(registered.sum())} of {num})")
    scene = rescale_scene(replace(scene, registered=registered), 1.0 / grid)
    tracks = scene.tracks
    sim = fit_to_model(scene, prediction.points, valid)
    if sim.degenerate:
        raise RefinementFailed("the refined points could not be registered to the model's depth")
    scene = apply_sim3(scene, sim, P0)
    if report.method == "bundle adjustment":  # the mapper's cameras owe nothing to the model's
        change = rotation_change(scene.camera_poses, P0)
        typical = float(np.median(change[registered])) if registered.any() else 0.0
        registered &= (change <= options.max_rotation_change) | (change <= 3.0 * typical)
    ratio = focal_of(scene.intrinsics) / focal_of(K0)
    registered &= (ratio <= options.max_focal_change) & (ratio >= 1.0 / options.max_focal_change)
    if registered.sum() < 2:
        raise RefinementFailed("fewer than two frames registered within the rotation and focal bounds")
    scene = only_registered(scene, registered, P0, K0)
    used = inliers & registered[tracks.frame]
    final = scene.with_tracks(used)
    fits = view_depth_fits(final, depth, options)
    consistent = consistent_depth_scales(fits[0], final.registered, options.max_depth_scale_spread)
    if not consistent[registered].all():
        registered &= consistent
        if registered.sum() < 2:
            raise RefinementFailed(
                "the refined frames disagree on the scene's scale (their depth scales onto the refined "
                f"points spread beyond {options.max_depth_scale_spread:g}x)"
            )
        scene = only_registered(scene, registered, P0, K0)
        used = inliers & registered[tracks.frame]
        final = scene.with_tracks(used)
        fits = view_depth_fits(final, depth, options)
    before = SparseScene(K0, P0, final.tracks, triangulate(final.tracks, P0, K0), np.ones(num, bool))
    report.error_before = mean_error(observation_errors(before))
    errors = observation_errors(final)
    report.error_after = mean_error(errors)
    report.observations = len(errors)
    report.registered = int(registered.sum())
    report.unregistered = [prediction.frame_names[i] for i in np.flatnonzero(~registered)]
    report.focal_change = (focal_of(scene.intrinsics) / focal_of(K0)).round(4).tolist()
    if not report.error_after < report.error_before:
        raise RefinementFailed(
            f"bundle adjustment did not lower the reprojection error ({report.error_before:.2f} -> "
            f"{report.error_after:.2f} px)"
        )
    return rebuild(prediction, final, depth, fits)


def only_registered(
    scene: SparseScene, registered: np.ndarray, P0: np.ndarray, K0: np.ndarray
) -> SparseScene:
    """The scene with `registered` (N,) and the model's poses P0 / intrinsics K0 for the other frames."""
    keep = registered[:, None, None]
    return replace(
        scene,
        registered=registered,
        camera_poses=np.where(keep, scene.camera_poses, P0),
        intrinsics=np.where(keep, scene.intrinsics, K0),
    )


def view_depth_fits(
    scene: SparseScene, depth: np.ndarray, options: RefineOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Per-view (scale (N,), shift (N,)) of the model's depth onto the scene's inlier points (relift)."""
    inlier = np.isfinite(observation_errors(scene))  # `scene` holds the inlier observations only
    return depth_fits(scene, depth, inlier, options.min_track_points, options.depth_shift)


def consistent_depth_scales(scale: np.ndarray, registered: np.ndarray, max_spread: float) -> np.ndarray:
    """(N,) bool: the registered frames whose depth scale (N,) lies within `max_spread` of the
    registered frames' median (unregistered frames: True)."""
    ok = np.ones(len(scale), bool)
    fitted = registered & (scale > 0)
    if fitted.sum() < 2:
        return ok
    spread = np.abs(np.log(np.where(fitted, scale, 1.0) / np.median(scale[fitted])))
    ok[registered] = (spread <= np.log(max_spread))[registered]
    return ok


def rotations_agree(a: SparseScene, b: SparseScene, frames: np.ndarray, bound: float = AGREE_DEGREES) -> bool:
    """Whether two solutions' relative rotations between `frames` ((N,) bool, at least two) agree
    within `bound` degrees (relative to the first of them)."""
    index = np.flatnonzero(frames)
    if len(index) < 2:
        return False
    first = index[0]
    rel_a = np.einsum("ji,njk->nik", a.camera_poses[first, :3, :3], a.camera_poses[index, :3, :3])
    rel_b = np.einsum("ji,njk->nik", b.camera_poses[first, :3, :3], b.camera_poses[index, :3, :3])
    return bool(rotation_change(rel_a, rel_b).max() <= bound)


def rotation_change(poses: np.ndarray, model_poses: np.ndarray) -> np.ndarray:
    """(N,) degrees between each refined camera rotation and the model's."""
    r = np.einsum("nji,njk->nik", np.asarray(poses, np.float64)[:, :3, :3], model_poses[:, :3, :3])
    cos = (np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def matching_grid(width: int, originals, match_size: int) -> float:
    """How many times finer than the prediction's pixel grid the keypoints are found (>= 1)."""
    if originals is None:
        return 1.0
    widths = [matching_image_size(o.shape[:2], match_size)[0] for o in originals]
    return max(1.0, float(np.median(widths)) / width)


def match_frames(
    images: np.ndarray, pairs, options: RefineOptions, report: RefineReport, originals=None, grid: float = 1.0
):
    """Keypoints per frame (on the prediction's pixel grid made `grid` times finer) and verified
    matches per pair (pairs with too few are left out)."""
    height, width = images.shape[1:3]
    matcher = make_matcher(report.matcher, options.max_keypoints)
    sources = (
        list(images) if originals is None else [matching_image(o, options.match_size) for o in originals]
    )
    features = [matcher.extract(image) for image in sources]
    sizes = [(source.shape[1], source.shape[0]) for source in sources]
    # pixel centres: x_grid + 0.5 = (x + 0.5) * grid * W / W0
    keypoints = [
        rescale_pixels(f.keypoints, np.array([width / w, height / h]) * grid)
        for f, (w, h) in zip(features, sizes)
    ]
    pair_matches = {}
    for i, j in pairs:
        raw = matcher.match(features[i], features[j], sizes[i], sizes[j])
        good = verified_matches(keypoints[i], keypoints[j], raw, options.max_error / 2, options.seed)
        report.matches += len(raw)
        if len(good) >= options.min_pair_inliers:
            pair_matches[(i, j)] = good
            report.inliers += len(good)
    report.pairs = len(pair_matches)
    return keypoints, pair_matches


def matching_image(image: np.ndarray, max_side: int) -> np.ndarray:
    """`image` (H, W, 3) uint8, down-sized (whole) to at most `max_side` pixels on its long side."""
    from PIL import Image

    size = matching_image_size(image.shape[:2], max_side)
    if size == (image.shape[1], image.shape[0]):
        return np.ascontiguousarray(image)
    return np.asarray(Image.fromarray(np.ascontiguousarray(image)).resize(size, Image.Resampling.LANCZOS))


def matching_image_size(shape: tuple[int, int], max_side: int) -> tuple[int, int]:
    """(width, height) of a (height, width) frame down-sized whole to at most `max_side`."""
    height, width = shape
    factor = min(1.0, max_side / max(height, width))
    return max(1, round(width * factor)), max(1, round(height * factor))


def rebuild(
    prediction: Prediction, scene: SparseScene, depth: np.ndarray, fits: tuple[np.ndarray, np.ndarray]
) -> Prediction:
    """The prediction on the scene's cameras: depth fitted per view (`fits`: `view_depth_fits`),
    points re-lifted, segment extents recomputed, measured tracks attached."""
    errors = observation_errors(scene)
    scale, offset = fits
    points, new_depth = relift(
        depth, prediction.points, scene.camera_poses, scene.intrinsics, scene.registered, scale, offset
    )
    valid = prediction.confidence >= prediction.min_confidence
    segments = segment_geometry(prediction.segments, prediction.instance[valid], points[valid])
    return replace(
        prediction,
        points=points,
        depth=new_depth,
        camera_poses=scene.camera_poses.astype(np.float32),
        intrinsics=scene.intrinsics.astype(np.float32),
        segments=segments,
        sparse=sparse_tracks(scene, errors, prediction.images),
    )


def sparse_tracks(scene: SparseScene, errors: np.ndarray, images: np.ndarray) -> SparseTracks:
    """The scene's tracks as `SparseTracks` (colour: the first observation's pixel)."""
    t: Tracks = scene.tracks
    height, width = images.shape[1:3]
    first = np.searchsorted(t.track, np.arange(t.num_tracks))
    col = np.clip(np.rint(t.xy[first, 0]).astype(np.int64), 0, width - 1)
    row = np.clip(np.rint(t.xy[first, 1]).astype(np.int64), 0, height - 1)
    total = np.bincount(t.track, weights=errors, minlength=t.num_tracks)
    count = np.bincount(t.track, minlength=t.num_tracks)
    return SparseTracks(
        xyz=scene.xyz,
        rgb=images[t.frame[first], row, col],
        error=total / np.maximum(count, 1),
        obs_point=t.track,
        obs_frame=t.frame,
        obs_xy=t.xy,
    )
