"""GLB scenes (trimesh): coloured points + camera frustums, for any glTF viewer.

Vertices are stored in pano3d's world frame (OpenCV axes: y down, z forward); the root node
carries the rotation diag(1, -1, -1) to glTF's y-up convention, so the scene shows upright.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from pano3d.export.frustums import frustum_segments

OPENCV_TO_GLTF = np.diag([1.0, -1.0, -1.0, 1.0])
FRUSTUM_COLOR = np.array([255, 64, 32, 255], np.uint8)


def scene_glb_bytes(
    xyz: np.ndarray,
    colors: np.ndarray,
    camera_poses: np.ndarray,
    intrinsics: np.ndarray,
    image_size: tuple[int, int],
    frustum_depth: float,
) -> bytes:
    """xyz (P, 3), colors (P, 3) uint8, camera_poses (N, 4, 4), intrinsics (N, 3, 3) -> GLB bytes.

    With no point (P = 0) the scene holds only the frustums (glTF has no empty point primitive).
    """
    scene = trimesh.Scene()
    if len(xyz):
        rgba = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)
        points = trimesh.PointCloud(np.asarray(xyz, np.float64), colors=rgba)
        scene.add_geometry(points, geom_name="points", node_name="points", transform=OPENCV_TO_GLTF)
    segments = frustum_segments(camera_poses, intrinsics, image_size, frustum_depth)
    for i, camera_segments in enumerate(segments):
        path = trimesh.load_path(camera_segments.astype(np.float64))
        path.colors = np.tile(FRUSTUM_COLOR, (len(path.entities), 1))
        scene.add_geometry(
            path, geom_name=f"camera_{i:04d}", node_name=f"camera_{i:04d}", transform=OPENCV_TO_GLTF
        )
    return scene.export(file_type="glb")


def write_glb(path: Path, *args, **kwargs) -> None:
    path.write_bytes(scene_glb_bytes(*args, **kwargs))
