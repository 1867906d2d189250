"""COLMAP model: colmap/sparse/0/{cameras,images,points3D}.{txt,bin} + colmap/images/.

One PINHOLE camera per frame. COLMAP puts the centre of the top-left pixel at (0.5, 0.5) while
pano3d's intrinsics put it at (0, 0), so the principal point is written shifted by +0.5.
images holds world-to-camera rotations as quaternions (qw qx qy qz, Hamilton, R = R(q)) and
translations t, with x_cam = R x_world + t, and each frame's 2D observations; points3D holds a
subsample of the confidence-filtered cloud, each point with its track (its own pixel, and the
pixels of other frames that see it at their predicted depth: `pano3d.export.colmap_tracks`) and
its mean reprojection error. A refined prediction (`--refine`) carries measured feature tracks
(`Prediction.sparse`): those are written instead, with their reprojection errors on the refined
cameras. The text and binary models hold the same data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.export.colmap_binary import ColmapModel, write_binary
from pano3d.export.colmap_tracks import PIXEL_CENTRE, build_tracks
from pano3d.export.pointcloud import PointCloud, valid_points
from pano3d.export.text_numbers import TextColumn, format_rows
from pano3d.prediction import Prediction


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    r = np.asarray(rotation, np.float64)
    trace = np.trace(r)
    candidates = [trace, r[0, 0], r[1, 1], r[2, 2]]
    best = int(np.argmax(candidates))
    if best == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = best - 1
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z) -> (3, 3) rotation (COLMAP's `qvec2rotmat`)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _orthonormal(rotation: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(rotation)
    fixed = u @ vt
    if np.linalg.det(fixed) < 0:
        u[:, -1] *= -1
        fixed = u @ vt
    return fixed


def colmap_model(prediction: Prediction, stems: list[str], cloud: PointCloud) -> ColmapModel:
    """The model of `prediction` with the points of `cloud` and their tracks."""
    height, width = prediction.images.shape[1:3]
    poses = np.asarray(prediction.camera_poses, np.float64).copy()
    qvec, tvec = [], []
    for pose in poses:
        pose[:3, :3] = _orthonormal(pose[:3, :3])
        w2c_rotation = pose[:3, :3].T
        qvec.append(rotation_to_quaternion(w2c_rotation))
        tvec.append(-w2c_rotation @ pose[:3, 3])
    K = prediction.intrinsics.astype(np.float64)
    params = np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2] + PIXEL_CENTRE, K[:, 1, 2] + PIXEL_CENTRE], axis=1)
    if prediction.sparse is not None:
        points = _measured_points(prediction)
    else:
        points = _cloud_points(prediction, cloud, poses, K)
    return ColmapModel(
        width=width,
        height=height,
        params=params,
        qvec=np.asarray(qvec),
        tvec=np.asarray(tvec),
        names=[f"{stem}.png" for stem in stems],
        **points,
    )


def _cloud_points(prediction: Prediction, cloud: PointCloud, poses: np.ndarray, K: np.ndarray) -> dict:
    """The points of `cloud` with the tracks of `pano3d.export.colmap_tracks`."""
    kept = valid_points(prediction, prediction.min_confidence)
    depth = prediction.depth
    if depth is None:  # camera z of the global points
        w2c = np.linalg.inv(poses)
        depth = np.einsum("nj,nhwj->nhw", w2c[:, 2, :3], prediction.points) + w2c[:, None, None, 2, 3]
    tracks = build_tracks(cloud.xyz, cloud.source_index, poses, K, depth, kept)
    return {
        "xyz": cloud.xyz.astype(np.float64),
        "rgb": cloud.rgb,
        "error": tracks.point_errors(len(cloud)),
        "obs_image": tracks.frame,
        "obs_point": tracks.point,
        "obs_xy": tracks.xy,
    }


def _measured_points(prediction: Prediction) -> dict:
    """The prediction's measured tracks (`--refine`), observations sorted by frame, then point."""
    sparse = prediction.sparse
    order = np.lexsort((sparse.obs_point, sparse.obs_frame))
    return {
        "xyz": np.asarray(sparse.xyz, np.float64),
        "rgb": np.asarray(sparse.rgb, np.uint8),
        "error": np.asarray(sparse.error, np.float64),
        "obs_image": np.asarray(sparse.obs_frame, np.int64)[order],
        "obs_point": np.asarray(sparse.obs_point, np.int64)[order],
        "obs_xy": np.asarray(sparse.obs_xy, np.float64)[order] + PIXEL_CENTRE,
    }


POINT_DECIMALS = 8  # points3D.txt X Y Z and ERROR, fixed-point (the .bin files keep full float64)


def _text_files(model: ColmapModel) -> dict[str, bytes]:
    cameras = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
    ]
    for i, (fx, fy, cx, cy) in enumerate(model.params, start=1):
        cameras.append(f"{i} PINHOLE {model.width} {model.height} {fx:.10g} {fy:.10g} {cx:.10g} {cy:.10g}")
    images = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    header = ("\n".join(images) + "\n").encode()
    starts = model.image_blocks()
    observations, offsets = format_rows(
        [
            TextColumn(model.obs_xy[:, 0], decimals=6),
            TextColumn(model.obs_xy[:, 1], decimals=6),
            TextColumn(model.obs_point + 1),
        ],
        ends_line=_last_of_runs(starts, len(model.obs_point)),
    )
    image_parts = [header]
    for i, name in enumerate(model.names):
        pose = " ".join(f"{v:.12g}" for v in (*model.qvec[i], *model.tvec[i]))
        image_parts.append(f"{i + 1} {pose} {i + 1} {name}\n".encode())
        image_parts.append(observations[offsets[starts[i]] : offsets[starts[i + 1]]] or b"\n")
    points = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    point_parts = [("\n".join(points) + "\n").encode()]
    by_point = np.argsort(model.obs_point, kind="stable")
    bounds = np.searchsorted(model.obs_point[by_point], np.arange(len(model.xyz) + 1))
    tracks, track_offsets = format_rows(
        [TextColumn(model.obs_image[by_point] + 1), TextColumn(model.point2d_index()[by_point])],
        ends_line=_last_of_runs(bounds, len(by_point)),
    )
    has_track = bounds[1:] > bounds[:-1]
    heads, head_offsets = format_rows(
        [TextColumn(np.arange(1, len(model.xyz) + 1))]
        + [TextColumn(model.xyz[:, k], decimals=POINT_DECIMALS) for k in range(3)]
        + [TextColumn(model.rgb[:, k]) for k in range(3)]
        + [TextColumn(model.error, decimals=POINT_DECIMALS)],
        ends_line=~has_track,
    )
    head_bounds, track_bounds = head_offsets.tolist(), track_offsets[bounds].tolist()
    for j in range(len(model.xyz)):
        point_parts.append(heads[head_bounds[j] : head_bounds[j + 1]])
        point_parts.append(tracks[track_bounds[j] : track_bounds[j + 1]])
    return {
        "cameras.txt": ("\n".join(cameras) + "\n").encode(),
        "images.txt": b"".join(image_parts),
        "points3D.txt": b"".join(point_parts),
    }


def _last_of_runs(starts: np.ndarray, count: int) -> np.ndarray:
    """(count,) bool: True at the last element of each run [starts[k], starts[k + 1])."""
    last = np.zeros(count, bool)
    ends = np.asarray(starts[1:]) - 1
    last[ends[ends >= np.asarray(starts[:-1])]] = True
    return last


def write_colmap(prediction: Prediction, out_dir: Path, stems: list[str], cloud: PointCloud) -> ColmapModel:
    """Write the COLMAP model (text and binary) and the frames (PNG) under out_dir/colmap/."""
    sparse = out_dir / "colmap" / "sparse" / "0"
    images_dir = out_dir / "colmap" / "images"
    sparse.mkdir(parents=True, exist_ok=True)
    images_dir.mkdir(parents=True, exist_ok=True)
    model = colmap_model(prediction, stems, cloud)
    for image, name in zip(prediction.images, model.names):
        Image.fromarray(image).save(images_dir / name)
    for name, text in _text_files(model).items():
        (sparse / name).write_bytes(text)
    write_binary(model, sparse)
    return model
