"""Per-scene HyperSim cameras from the toolkit's `metadata_camera_parameters.csv` (package data from
apple/ml-hypersim @ c85b2879, `contrib/mikeroberts3000/`; licence in `hypersim_data/LICENSE`).

Each scene row holds `M_proj` (4x4), an OpenGL-style projection of camera-space points [x, y, z, 1] (camera
looks down -z, +y up) to clip space, and the render size. Many scenes use V-Ray tilt-shift parameters, so
`M_proj` is not the standard 60° matrix: its principal point moves (M_proj[0|1, 2]), it can have skew
(M_proj[0, 1], M_proj[1, 0]) and a tilted image plane (M_proj[3, 0|1]).

Derivation (toolkit conventions): with m = M_proj, rows 0, 1 and 3 map x_gl to (ndc_x·w, ndc_y·w, w) (row 2
is the depth buffer, columns 3 are 0). The toolkit's ray-casting example, checked there against rendered
depth, puts pixel column j at ndc_x = (2j + 1) / W − 1 and row i at ndc_y = 1 − (2i + 1) / H, so in integer
pixel coordinates (centre of pixel (j, i) at (j, i))
    [u, v, 1]·w = S · m[[0, 1, 3], :3] · x_gl,   S = [[W/2, 0, W/2 − ½], [0, −H/2, H/2 − ½], [0, 0, 1]].
With x_gl = F · x_cv, F = diag(1, −1, −1) (OpenCV axes), P = S · m[[0, 1, 3], :3] · F is a 3x3 pinhole
projection of OpenCV camera points. Its RQ decomposition P = K · R (K upper triangular with a positive
diagonal, R a rotation) gives the intrinsics K (skew K[0, 1] kept) and the rotation R of the effective
optical axis; the camera-to-world pose becomes c2w_cv · R^T so that K applies to it. For the standard camera
R = I and K = [[W/2 / tan 30°, 0, (W − 1)/2], [0, same, (H − 1)/2], [0, 0, 1]]. The toolkit's
`M_cam_from_uv` (pixel -> ray) is, per row, the inverse of the same matrix; a test checks our rays with it.
"""

from __future__ import annotations

import csv
import warnings
from functools import lru_cache
from importlib import resources

import numpy as np
import scipy.linalg

from pano3d.errors import UserError
from pano3d.geometry.arrays import scale_intrinsics

CSV_NAME = "metadata_camera_parameters.csv"
GL_TO_CV = np.diag([1.0, -1.0, -1.0])


@lru_cache(maxsize=1)
def camera_table() -> dict[str, dict[str, str]]:
    """scene name -> its CSV row (strings), from the package data."""
    text = resources.files("pano3d.data.real").joinpath("hypersim_data", CSV_NAME).read_text(encoding="utf-8")
    return {row["scene_name"]: row for row in csv.DictReader(text.splitlines())}


def projection_matrix(row: dict[str, str]) -> np.ndarray:
    """M_proj (4, 4) of a CSV row."""
    try:
        return np.array([[float(row[f"M_proj_{i}{j}"]) for j in range(4)] for i in range(4)])
    except (KeyError, ValueError) as exc:
        raise UserError(f"HyperSim camera row of {row.get('scene_name')}: bad M_proj ({exc})") from None


def intrinsics_from_projection(m_proj: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), R (3, 3)): pixel ~ K · R · x_cv for OpenCV camera points x_cv (module docstring)."""
    m = np.asarray(m_proj, np.float64)
    if np.any(m[[0, 1, 3], 3] != 0):
        raise UserError("HyperSim M_proj with a translation column is not a pinhole camera")
    screen = np.array([[width / 2, 0, width / 2 - 0.5], [0, -height / 2, height / 2 - 0.5], [0, 0, 1]])
    p = screen @ m[[0, 1, 3], :3] @ GL_TO_CV
    k, r = scipy.linalg.rq(p)
    signs = np.diag(np.sign(np.diag(k)))  # positive focal lengths and k[2, 2]
    k, r = k @ signs, signs @ r
    if np.linalg.det(r) < 0:  # P is defined up to scale: flip both so that R is a rotation
        k, r = -k, -r
    return k / k[2, 2], r


def scene_camera(scene_name: str, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), R (3, 3)) of a HyperSim scene for images of (height, width); the published parameters are
    for the render size and are scaled to other sizes. Scenes missing from the table get the standard camera
    (with a warning)."""
    row = camera_table().get(scene_name)
    if row is None:
        message = f"HyperSim scene {scene_name} is not in {CSV_NAME}; assuming the standard 60° camera"
        warnings.warn(message, stacklevel=2)
        return standard_intrinsics(height, width), np.eye(3)
    render = (int(float(row["settings_output_img_height"])), int(float(row["settings_output_img_width"])))
    k, r = intrinsics_from_projection(projection_matrix(row), *render)
    if render != (height, width):
        if abs(width - height * render[1] / render[0]) > 1.0:  # not the same aspect ratio (± 1 px)
            raise UserError(
                f"HyperSim scene {scene_name}: images are {height}x{width} but the scene renders at "
                f"{render[0]}x{render[1]}; only resizing that keeps the aspect ratio is supported"
            )
        k = scale_intrinsics(k, render, (height, width))
    return k, r


def standard_intrinsics(height: int, width: int) -> np.ndarray:
    """HyperSim's standard camera: 60° horizontal field of view, square pixels, centred principal point."""
    focal = (width / 2) / np.tan(np.radians(30.0))
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])
