"""GLB scenes (trimesh): coloured points + camera frustums, for any glTF viewer.

Vertices are stored in pano3d's world frame (OpenCV axes: y down, z forward); the root node
carries the rotation diag(1, -1, -1) to glTF's y-up convention, so the scene shows upright.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import trimesh

from pano3d.export.frustums import frustum_segments

OPENCV_TO_GLTF = np.diag([1.0, -1.0, -1.0, 1.0])
FRUSTUM_COLOR = np.array([255, 64, 32, 255], np.uint8)
_JSON_CHUNK, _BIN_CHUNK = 0x4E4F534A, 0x004E4942  # "JSON", "BIN\0" little-endian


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


def recolored_glb(glb: bytes, colors: np.ndarray) -> bytes:
    """A GLB from `scene_glb_bytes` with its points' colours replaced by colors (P, 3) uint8.

    The same scene as `scene_glb_bytes` writes with these colours: the binary chunk differs only
    in the COLOR_0 bytes of the "points" mesh, the JSON only in that accessor's min / max. Used for
    the semantic and instance scenes, so trimesh builds the glTF once instead of three times (its
    point export goes through Python lists: ~0.5 s per scene of 10^5 points).
    """
    magic, version, _ = struct.unpack_from("<4sII", glb, 0)
    json_length, json_type = struct.unpack_from("<II", glb, 12)
    bin_length, bin_type = struct.unpack_from("<II", glb, 20 + json_length)
    if magic != b"glTF" or json_type != _JSON_CHUNK or bin_type != _BIN_CHUNK:
        raise ValueError("not a GLB with a JSON chunk followed by a binary chunk")
    tree = json.loads(glb[20 : 20 + json_length])
    meshes = [m for m in tree.get("meshes", []) if m.get("name") == "points"]
    if not meshes and not len(colors):
        return glb  # no points: only the frustums, whose colour does not change
    if len(meshes) != 1:
        raise ValueError("the GLB has no single 'points' mesh")
    accessor = tree["accessors"][meshes[0]["primitives"][0]["attributes"]["COLOR_0"]]
    view = tree["bufferViews"][accessor["bufferView"]]
    if (accessor["componentType"], accessor["type"], accessor["count"]) != (5121, "VEC4", len(colors)):
        found = f"{accessor['count']} {accessor['type']}"
        raise ValueError(f"COLOR_0 holds {found} values, not {len(colors)} RGBA")
    if view.get("byteStride", 4) != 4:
        raise ValueError("interleaved COLOR_0 buffer views are not supported")
    rgba = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1).astype(np.uint8)
    accessor["min"], accessor["max"] = rgba.min(axis=0).tolist(), rgba.max(axis=0).tolist()
    binary = bytearray(glb[28 + json_length : 28 + json_length + bin_length])
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    binary[start : start + rgba.nbytes] = rgba.tobytes()
    text = json.dumps(tree, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # glTF: chunks are 4-byte aligned, JSON padded with spaces
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<4sII", magic, version, total),
            struct.pack("<II", len(text), _JSON_CHUNK),
            text,
            struct.pack("<II", len(binary), _BIN_CHUNK),
            bytes(binary),
        ]
    )


def write_scene_glbs(
    folder: Path,
    xyz: np.ndarray,
    colorings: dict[str, np.ndarray],
    camera_poses: np.ndarray,
    intrinsics: np.ndarray,
    image_size: tuple[int, int],
    frustum_depth: float,
) -> None:
    """One GLB per entry of colorings {file name: colors (P, 3) uint8} of the same points and cameras.

    trimesh builds the first; the others are `recolored_glb` copies of it.
    """
    (first_name, first_colors), *others = colorings.items()
    first = scene_glb_bytes(xyz, first_colors, camera_poses, intrinsics, image_size, frustum_depth)
    (folder / first_name).write_bytes(first)
    for name, colors in others:
        (folder / name).write_bytes(recolored_glb(first, colors))
