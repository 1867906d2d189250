"""Cameras rebuilt from the matches alone: pycolmap's incremental mapping (COLMAP's mapper).

Used where the model's cameras are too far off to adjust from. The verified matches and keypoints
go into a temporary COLMAP database (one SIMPLE_PINHOLE camera per frame, or one shared, started
at the model's focal); the mapper registers frames, triangulates and bundle-adjusts. The largest
model is returned in its own frame and scale (`pano3d.refine.align` registers it to the model's
depth). Frames it does not register are marked unregistered.

The mapper starts from a focal prior and refines the focal (with three frames or more); a prior
far from the truth can stop it from finding an initial pair or register few frames, and the
model's focal may be far off. So it is run from the model's focal and from COLMAP's own prior
without EXIF data (1.2 x the long side), and from the model's focal x 0.6 and x 1.6 where those
differ by more than 10 %: the result that registers the most frames (after `bundle.adjust`),
then the lowest mean reprojection error, is kept; it stops at the first that registers all.
Two frames cannot observe the focal: only the model's is used.

Where the mapper builds nothing (COLMAP discards the initial pair of a two-frame input, such as a
rectified stereo pair), the scene starts from the best pair's relative pose alone: COLMAP's
calibrated two-view geometry of the pair with the most verified matches (its essential matrix
with the model's focal; for a pair the focal cannot be told from the images, and the direction
of a lateral baseline does not depend on it), the other frames unregistered.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pano3d.refine.bundle import adjust, focal_of
from pano3d.refine.connectivity import registered_frames
from pano3d.refine.matching import COLMAP_PIXEL_CENTRE
from pano3d.refine.sparse import SparseScene, mean_error, observation_errors, triangulate
from pano3d.refine.tracks import Tracks

PRIOR_FACTORS = (0.6, 1.6)  # tried around the model's focal
COLMAP_PRIOR = 1.2  # x the long side: COLMAP's focal prior for an image without EXIF data
DISTINCT_PRIORS = 1.1
# 2D-3D inliers the mapper needs to register a frame: COLMAP's 30 is made for photos with thousands
# of features; frames matched at a few hundred pixels have a few hundred, and 30 stopped the mapper
# half-way through a 24-frame sequence whose every frame the adjustment from the model registers.
# So 1.5 % of a frame's features (median over the frames), within [15, 30] (docs/refine.md step 5)
POSE_INLIERS_PER_FEATURE = 0.015
POSE_INLIERS_RANGE = (15, 30)


@dataclass
class Mapped:
    """A mapper result after `bundle.adjust`: the scene, its (M,) inlier observations, the (N,)
    registered frames, the focal prior (pixels of the matching grid) and the mean inlier error."""

    scene: SparseScene
    inliers: np.ndarray
    registered: np.ndarray
    prior: float
    error: float


def focal_priors(intrinsics: np.ndarray, size: tuple[int, int]) -> list[float]:
    """The focal priors to map from (module doc), the model's first."""
    model = float(np.median(focal_of(intrinsics)))
    if len(intrinsics) < 3:
        return [model]
    priors = [model]
    for candidate in (COLMAP_PRIOR * max(size), *(model * f for f in PRIOR_FACTORS)):
        if all(max(candidate / p, p / candidate) > DISTINCT_PRIORS for p in priors):
            priors.append(candidate)
    return priors


def pose_inliers(keypoints: list[np.ndarray]) -> int:
    """The mapper's minimum 2D-3D inliers to register a frame, from the frames' feature counts."""
    low, high = POSE_INLIERS_RANGE
    features = float(np.median([len(k) for k in keypoints]))
    return int(np.clip(round(POSE_INLIERS_PER_FEATURE * features), low, high))


def map_cameras(
    keypoints: list[np.ndarray],
    pair_matches: dict[tuple[int, int], np.ndarray],
    tracks: Tracks,
    intrinsics: np.ndarray,
    size: tuple[int, int],
    shared: bool,
    max_error: float,
    min_points: int,
    seed: int,
) -> Mapped | None:
    """The best mapping over the focal priors (module doc), or None when none registers two frames.
    intrinsics (N, 3, 3): the model's on the matching grid; size = (width, height)."""
    best = None
    for prior in focal_priors(intrinsics, size):
        K = np.array(intrinsics, np.float64)
        K[:, :2, :2] *= prior / float(np.median(focal_of(K)))  # per-frame focals keep their ratios
        mapped = incremental_mapping(keypoints, pair_matches, tracks, K, size, shared, seed)
        if mapped is None:
            continue
        scene, inliers = adjust(mapped, *size, shared, max_error)
        registered = registered_frames(scene, inliers, min_points)
        error = mean_error(observation_errors(scene)[inliers & registered[scene.tracks.frame]])
        result = Mapped(scene, inliers, registered, prior, error)
        if best is None or (registered.sum(), -error) > (best.registered.sum(), -best.error):
            best = result
        if registered.all():
            break
    return best if best is not None and best.registered.sum() >= 2 else None


def incremental_mapping(
    keypoints: list[np.ndarray],
    pair_matches: dict[tuple[int, int], np.ndarray],
    tracks: Tracks,
    intrinsics: np.ndarray,
    size: tuple[int, int],
    shared: bool,
    seed: int,
) -> SparseScene | None:
    """A `SparseScene` over `tracks` with the mapper's cameras and points, or None when it registers
    fewer than two frames. size = (width, height)."""
    import pycolmap

    width, height = size
    num = len(keypoints)
    focal = focal_of(intrinsics)
    K = np.asarray(intrinsics, np.float64)
    with tempfile.TemporaryDirectory(prefix="pano3d-refine-") as tmp:
        database = Path(tmp) / "database.db"
        with pycolmap.Database.open(str(database)) as db:
            camera_ids = []
            for i in range(num):
                if shared and i > 0:
                    camera_ids.append(camera_ids[0])
                    continue
                f = float(np.median(focal)) if shared else float(focal[i])
                camera = pycolmap.Camera.create_from_model_name(1, "SIMPLE_PINHOLE", f, width, height)
                camera.params = [f, K[i, 0, 2] + COLMAP_PIXEL_CENTRE, K[i, 1, 2] + COLMAP_PIXEL_CENTRE]
                camera.has_prior_focal_length = True
                camera_ids.append(db.write_camera(camera))
            rig_of = {}
            for cid in sorted(set(camera_ids)):
                rig = pycolmap.Rig()
                rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid))
                rig_of[cid] = db.write_rig(rig)
            for i in range(num):
                image_id = db.write_image(pycolmap.Image(name=f"{i:06d}.png", camera_id=camera_ids[i]))
                assert image_id == i + 1
                frame = pycolmap.Frame()
                frame.rig_id = rig_of[camera_ids[i]]
                frame.add_data_id(
                    pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_ids[i]), image_id)
                )
                db.write_frame(frame)
                db.write_keypoints(
                    image_id, (np.asarray(keypoints[i]) + COLMAP_PIXEL_CENTRE).astype(np.float32)
                )
            cameras = {cid: db.read_camera(cid) for cid in set(camera_ids)}
            for (i, j), matches in pair_matches.items():
                if not len(matches):
                    continue
                m = matches.astype(np.uint32)
                db.write_matches(i + 1, j + 1, m)
                # the matches passed the fundamental-matrix RANSAC (`verify`): stored as they are (the
                # mapper estimates its initial pair's geometry itself; estimating E / F / H of every
                # pair again here took as long as the mapping, docs/performance.md section 10)
                geometry = pycolmap.TwoViewGeometry()
                geometry.config = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
                geometry.inlier_matches = m
                db.write_two_view_geometry(i + 1, j + 1, geometry)
        options = pycolmap.IncrementalPipelineOptions()
        options.multiple_models = False
        options.extract_colors = False
        options.num_threads = 1
        options.random_seed = int(seed)
        options.min_num_matches = 15
        options.ba_refine_principal_point = False
        options.ba_refine_focal_length = num >= 3  # as `refine.focal_observable`
        options.mapper.abs_pose_refine_focal_length = num >= 3
        options.ba_refine_extra_params = False
        options.mapper.init_min_num_inliers = 50
        options.mapper.init_min_tri_angle = 1.0
        options.mapper.abs_pose_min_num_inliers = pose_inliers(keypoints)
        (Path(tmp) / "images").mkdir()
        (Path(tmp) / "out").mkdir()
        reconstructions = pycolmap.incremental_mapping(
            str(database), str(Path(tmp) / "images"), str(Path(tmp) / "out"), options
        )
    rec = max(reconstructions.values(), key=lambda r: r.num_reg_images(), default=None)
    if rec is None or rec.num_reg_images() < 2:
        return two_view_start(keypoints, pair_matches, cameras, camera_ids, tracks, K)
    return _scene_from_mapper(rec, tracks, K, num)


def two_view_start(
    keypoints: list[np.ndarray],
    pair_matches: dict[tuple[int, int], np.ndarray],
    cameras: dict,
    camera_ids: list[int],
    tracks: Tracks,
    intrinsics: np.ndarray,
) -> SparseScene | None:
    """The pair with the most inliers of a calibrated two-view geometry (COLMAP's, relative pose
    known; `cameras`: pycolmap cameras by id, `camera_ids` (N,) each frame's), at unit baseline,
    its points triangulated; other frames unregistered. None without such a pair."""
    import pycolmap

    options = pycolmap.TwoViewGeometryOptions()
    options.compute_relative_pose = True
    geometries = {}
    for (i, j), matches in pair_matches.items():
        if len(matches):
            geometries[(i, j)] = pycolmap.estimate_two_view_geometry(
                cameras[camera_ids[i]],
                np.asarray(keypoints[i], np.float64) + COLMAP_PIXEL_CENTRE,
                cameras[camera_ids[j]],
                np.asarray(keypoints[j], np.float64) + COLMAP_PIXEL_CENTRE,
                matches.astype(np.uint32),
                options,
            )
    calibrated = [
        (len(g.inlier_matches), pair)
        for pair, g in geometries.items()
        if g.config == pycolmap.TwoViewGeometryConfiguration.CALIBRATED and g.cam2_from_cam1 is not None
    ]
    if not calibrated:
        return None
    i, j = max(calibrated)[1]
    num = len(intrinsics)
    poses = np.tile(np.eye(4), (num, 1, 1))
    w2c = np.eye(4)
    w2c[:3, :4] = geometries[(i, j)].cam2_from_cam1.matrix()
    poses[j] = np.linalg.inv(w2c)
    registered = np.zeros(num, bool)
    registered[[i, j]] = True
    K = np.array(intrinsics, np.float64)
    return SparseScene(K, poses, tracks, triangulate(tracks, poses, K, registered), registered)


def _scene_from_mapper(rec, tracks: Tracks, intrinsics: np.ndarray, num: int) -> SparseScene:
    """Cameras of the mapper's registered images; each track's point = the mapper's 3D point that
    most of its observations see (NaN where none)."""
    K = np.array(intrinsics, np.float64)
    poses = np.tile(np.eye(4), (num, 1, 1))
    registered = np.zeros(num, bool)
    point_of_obs = np.full(len(tracks.track), -1, np.int64)
    for image_id, image in rec.images.items():
        if not image.has_pose:
            continue
        i = image_id - 1
        registered[i] = True
        f, cx, cy = rec.cameras[image.camera_id].params
        K[i] = [[f, 0, cx - COLMAP_PIXEL_CENTRE], [0, f, cy - COLMAP_PIXEL_CENTRE], [0, 0, 1]]
        w2c = np.eye(4)
        w2c[:3, :4] = image.cam_from_world().matrix()
        poses[i] = np.linalg.inv(w2c)
        rows = np.flatnonzero(tracks.frame == i)
        for r in rows:
            p2d = image.points2D[int(tracks.keypoint[r])]
            if p2d.has_point3D():
                point_of_obs[r] = p2d.point3D_id
    xyz = np.full((tracks.num_tracks, 3), np.nan)
    for k in range(tracks.num_tracks):
        ids = point_of_obs[tracks.track == k]
        ids = ids[ids >= 0]
        if len(ids):
            values, counts = np.unique(ids, return_counts=True)
            xyz[k] = rec.points3D[int(values[counts.argmax()])].xyz
    return SparseScene(K, poses, tracks, xyz, registered)
