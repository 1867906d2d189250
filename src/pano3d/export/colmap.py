"""COLMAP model: colmap/sparse/0/{cameras,images,points3D}.{txt,bin} + colmap/images/.

One PINHOLE camera per frame. COLMAP puts the centre of the top-left pixel at (0.5, 0.5) while
pano3d's intrinsics put it at (0, 0), so the principal point is written shifted by +0.5.
images holds world-to-camera rotations as quaternions (qw qx qy qz, Hamilton, R = R(q)) and
translations t, with x_cam = R x_world + t, and each frame's 2D observations; points3D holds a
subsample of the confidence-filtered cloud, each point with its track (its own pixel, and the
pixels of other frames that see it at their predicted depth: `pano3d.export.colmap_tracks`) and
its mean reprojection error. The text and binary models hold the same data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.export.colmap_binary import ColmapModel, write_binary
from pano3d.export.colmap_tracks import PIXEL_CENTRE, build_tracks
from pano3d.export.pointcloud import PointCloud, valid_points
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
    kept = valid_points(prediction, prediction.min_confidence)
    depth = prediction.depth
    if depth is None:  # camera z of the global points
        w2c = np.linalg.inv(poses)
        depth = np.einsum("nj,nhwj->nhw", w2c[:, 2, :3], prediction.points) + w2c[:, None, None, 2, 3]
    tracks = build_tracks(cloud.xyz, cloud.source_index, poses, K, depth, kept)
    return ColmapModel(
        width=width,
        height=height,
        params=params,
        qvec=np.asarray(qvec),
        tvec=np.asarray(tvec),
        names=[f"{stem}.png" for stem in stems],
        xyz=cloud.xyz.astype(np.float64),
        rgb=cloud.rgb,
        error=tracks.point_errors(len(cloud)),
        obs_image=tracks.frame,
        obs_point=tracks.point,
        obs_xy=tracks.xy,
    )


def _text_files(model: ColmapModel) -> dict[str, list[str]]:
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
    starts = model.image_blocks()
    for i, name in enumerate(model.names):
        pose = " ".join(f"{v:.12g}" for v in (*model.qvec[i], *model.tvec[i]))
        images.append(f"{i + 1} {pose} {i + 1} {name}")
        block = slice(starts[i], starts[i + 1])
        values = np.column_stack([model.obs_xy[block], model.obs_point[block] + 1]).ravel().tolist()
        images.append(" ".join(["%.6f %.6f %d"] * (len(values) // 3)) % tuple(values))  # noqa: UP031
    points = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    by_point = np.argsort(model.obs_point, kind="stable")
    track = np.column_stack([model.obs_image[by_point] + 1, model.point2d_index()[by_point]]).ravel()
    bounds = 2 * np.searchsorted(model.obs_point[by_point], np.arange(len(model.xyz) + 1))
    pairs = (" ".join(["%d"] * len(track)) % tuple(track.tolist())).split(" ")  # noqa: UP031
    # one %-format call per line or per image: 3x faster than f-strings on 10^6 observations
    bounds = bounds.tolist()
    rows = zip(model.xyz.tolist(), model.rgb.tolist(), model.error.tolist(), bounds, bounds[1:])
    for j, (xyz, rgb, error, lo, hi) in enumerate(rows, start=1):
        head = "%d %.7g %.7g %.7g %d %d %d %.6g " % (j, *xyz, *rgb, error)  # noqa: UP031
        points.append(head + " ".join(pairs[lo:hi]))
    return {"cameras.txt": cameras, "images.txt": images, "points3D.txt": points}


def write_colmap(prediction: Prediction, out_dir: Path, stems: list[str], cloud: PointCloud) -> ColmapModel:
    """Write the COLMAP model (text and binary) and the frames (PNG) under out_dir/colmap/."""
    sparse = out_dir / "colmap" / "sparse" / "0"
    images_dir = out_dir / "colmap" / "images"
    sparse.mkdir(parents=True, exist_ok=True)
    images_dir.mkdir(parents=True, exist_ok=True)
    model = colmap_model(prediction, stems, cloud)
    for image, name in zip(prediction.images, model.names):
        Image.fromarray(image).save(images_dir / name)
    for name, lines in _text_files(model).items():
        (sparse / name).write_text("\n".join(lines) + "\n", encoding="utf-8")
    write_binary(model, sparse)
    return model
