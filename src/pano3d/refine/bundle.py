"""Bundle adjustment of a `SparseScene` with pycolmap: poses, points and a shared or per-frame focal.

Each frame is one COLMAP image (SIMPLE_PINHOLE: one focal f = sqrt(fx fy), the principal point
fixed at the model's); "shared" puts every frame on one camera. The loss is Cauchy (robust to the
matches RANSAC let through), the gauge is fixed by two cameras' poses (COLMAP's
TWO_CAMS_FROM_WORLD). Only registered frames and points seen by >= 2 of them take part.
`adjust` runs rounds of it with outlier removal (4x then 1x `max_error`) and re-triangulation.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pano3d.refine.matching import COLMAP_PIXEL_CENTRE
from pano3d.refine.sparse import SparseScene, observation_errors, triangulate

ROUNDS = 3
# Ceres' own default; COLMAP sets 0 (never stop on the cost), so most solves ran the full 100
# iterations for the last 1e-6 of the cost (docs/performance.md section 10)
FUNCTION_TOLERANCE = 1e-6


def focal_of(intrinsics: np.ndarray) -> np.ndarray:
    """(N,) single focal sqrt(fx fy) of (N, 3, 3) intrinsics."""
    K = np.asarray(intrinsics, np.float64)
    return np.sqrt(np.abs(K[:, 0, 0] * K[:, 1, 1]))


def to_reconstruction(
    scene: SparseScene, width: int, height: int, shared: bool, names: list[str] | None = None
):
    """A pycolmap.Reconstruction of the registered frames (image id = frame + 1) and finite points;
    also returns {point3D id: track index}."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    K = np.asarray(scene.intrinsics, np.float64)
    focal = focal_of(K)
    frames = np.flatnonzero(scene.registered)
    for n, i in enumerate(frames):
        if shared and n > 0:
            continue
        f = float(np.median(focal[frames])) if shared else float(focal[i])
        camera = pycolmap.Camera.create_from_model_name(int(i) + 1, "SIMPLE_PINHOLE", f, width, height)
        camera.params = [f, K[i, 0, 2] + COLMAP_PIXEL_CENTRE, K[i, 1, 2] + COLMAP_PIXEL_CENTRE]
        rec.add_camera_with_trivial_rig(camera)
    first = int(frames[0]) + 1
    t = scene.tracks
    for i in frames:
        rows = np.flatnonzero(t.frame == i)
        image = pycolmap.Image(
            name=names[i] if names else f"{i:06d}.png",
            keypoints=t.xy[rows] + COLMAP_PIXEL_CENTRE,
            camera_id=first if shared else int(i) + 1,
            image_id=int(i) + 1,
        )
        w2c = np.linalg.inv(np.asarray(scene.camera_poses[i], np.float64))
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(w2c[:3, :4]))
    index_in_frame = np.zeros(len(t.track), np.int64)
    for i in frames:
        rows = np.flatnonzero(t.frame == i)
        index_in_frame[rows] = np.arange(len(rows))
    point_of = {}
    on_registered = scene.registered[t.frame]
    starts = np.searchsorted(t.track, np.arange(t.num_tracks + 1))
    for k in range(t.num_tracks):
        rows = np.arange(starts[k], starts[k + 1])
        rows = rows[on_registered[rows]]
        if len(rows) < 2 or not np.isfinite(scene.xyz[k]).all():
            continue
        track = pycolmap.Track(
            [pycolmap.TrackElement(int(t.frame[r]) + 1, int(index_in_frame[r])) for r in rows]
        )
        point_of[rec.add_point3D(scene.xyz[k], track)] = k
    return rec, point_of


def from_reconstruction(scene: SparseScene, rec, point_of: dict[int, int]) -> SparseScene:
    """The scene with the cameras and points of `rec` (frames and tracks not in it unchanged)."""
    K = np.array(scene.intrinsics, np.float64)
    poses = np.array(scene.camera_poses, np.float64)
    for image_id, image in rec.images.items():
        i = image_id - 1
        f, cx, cy = rec.cameras[image.camera_id].params
        K[i] = [[f, 0, cx - COLMAP_PIXEL_CENTRE], [0, f, cy - COLMAP_PIXEL_CENTRE], [0, 0, 1]]
        w2c = np.eye(4)
        w2c[:3, :4] = image.cam_from_world().matrix()
        poses[i] = np.linalg.inv(w2c)
    xyz = np.array(scene.xyz, np.float64)
    for point_id, k in point_of.items():
        xyz[k] = rec.points3D[point_id].xyz if rec.exists_point3D(point_id) else np.nan
    return replace(scene, intrinsics=K, camera_poses=poses, xyz=xyz)


def bundle_adjust(
    scene: SparseScene,
    width: int,
    height: int,
    shared: bool,
    refine_focal: bool = True,
    iterations: int = 100,
) -> SparseScene:
    """One robust bundle adjustment of the registered frames' poses, focal(s) and points."""
    import pycolmap

    if scene.registered.sum() < 2:
        return scene
    rec, point_of = to_reconstruction(scene, width, height, shared)
    if not point_of:
        return scene
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = refine_focal
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    options.ceres.loss_function_scale = 1.0
    options.ceres.solver_options.max_num_iterations = iterations
    options.ceres.solver_options.function_tolerance = FUNCTION_TOLERANCE
    options.ceres.solver_options.num_threads = 1
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.images:
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
    return from_reconstruction(scene, rec, point_of)


def focal_observable(scene: SparseScene) -> bool:
    """Whether to adjust focal lengths: with three registered frames or more. Two views cannot tell
    a focal from the baseline in the common near-lateral motion (a rectified stereo pair's focal
    ran off 3x in the Middlebury test), so a pair keeps the model's focal."""
    return int(scene.registered.sum()) >= 3


def adjust(scene: SparseScene, width: int, height: int, shared: bool, max_error: float, rounds: int = ROUNDS):
    """Rounds of bundle adjustment, outlier removal and re-triangulation of lost points.

    Returns (scene, (M,) bool inlier mask over `scene.tracks`' observations)."""
    tracks = scene.tracks
    keep = np.ones(len(tracks.track), bool)
    current = scene
    for r in range(rounds):
        threshold = max_error * (4.0 if r == 0 else 1.0)
        work = replace(current, tracks=tracks)
        missing = ~np.isfinite(work.xyz).all(axis=1)
        if missing.any():
            sub = triangulate(tracks, work.camera_poses, work.intrinsics, work.registered)
            work.xyz[missing] = sub[missing]
        sub_scene = work.with_tracks(keep)
        sub_scene = bundle_adjust(sub_scene, width, height, shared, refine_focal=focal_observable(sub_scene))
        kept, old = tracks.subset(keep)
        xyz = np.full_like(work.xyz, np.nan)
        xyz[old] = sub_scene.xyz
        current = replace(sub_scene, tracks=tracks, xyz=xyz)
        errors = observation_errors(current)
        keep = errors < threshold
    errors = observation_errors(current)
    return current, errors < max_error
