"""COLMAP text model: colmap/sparse/0/{cameras,images,points3D}.txt + colmap/images/.

One PINHOLE camera per frame. COLMAP puts the centre of the top-left pixel at (0.5, 0.5) while
pano3d's intrinsics put it at (0, 0), so the principal point is written shifted by +0.5.
images.txt holds world-to-camera rotations as quaternions (qw qx qy qz, Hamilton, R = R(q)) and
translations t, with x_cam = R x_world + t; the 2D point line of each image is left empty.
points3D.txt holds a subsample of the confidence-filtered cloud with empty tracks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.export.pointcloud import PointCloud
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


def write_colmap(prediction: Prediction, out_dir: Path, stems: list[str], cloud: PointCloud) -> None:
    """Write the COLMAP model and the frames (PNG) under out_dir/colmap/."""
    sparse = out_dir / "colmap" / "sparse" / "0"
    images_dir = out_dir / "colmap" / "images"
    sparse.mkdir(parents=True, exist_ok=True)
    images_dir.mkdir(parents=True, exist_ok=True)
    height, width = prediction.images.shape[1:3]
    cameras = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
    ]
    images = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for i, (pose, K, stem) in enumerate(zip(prediction.camera_poses, prediction.intrinsics, stems), start=1):
        fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5))
        cameras.append(f"{i} PINHOLE {width} {height} {fx:.10g} {fy:.10g} {cx:.10g} {cy:.10g}")
        w2c_rotation = _orthonormal(pose[:3, :3].astype(np.float64)).T
        translation = -w2c_rotation @ pose[:3, 3].astype(np.float64)
        qw, qx, qy, qz = rotation_to_quaternion(w2c_rotation)
        tx, ty, tz = translation
        name = f"{stem}.png"
        images.append(f"{i} {qw:.12g} {qx:.12g} {qy:.12g} {qz:.12g} {tx:.12g} {ty:.12g} {tz:.12g} {i} {name}")
        images.append("")
        Image.fromarray(prediction.images[i - 1]).save(images_dir / name)
    points = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]",
    ]
    for j, (xyz, rgb) in enumerate(zip(cloud.xyz.astype(np.float64), cloud.rgb), start=1):
        points.append(f"{j} {xyz[0]:.7g} {xyz[1]:.7g} {xyz[2]:.7g} {rgb[0]} {rgb[1]} {rgb[2]} 0")
    for name, lines in (("cameras.txt", cameras), ("images.txt", images), ("points3D.txt", points)):
        (sparse / name).write_text("\n".join(lines) + "\n", encoding="utf-8")
