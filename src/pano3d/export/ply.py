"""Binary little-endian PLY point clouds with confidence and labels (numpy, no plyfile: GPL).

Vertex properties: x y z (float), red green blue (uchar), confidence (float), semantic (int,
-1 none), instance (int, 0 none). trimesh, Open3D and CloudCompare read it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pano3d.export.pointcloud import PointCloud
from pano3d.utils.atomic import atomic_path

VERTEX_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("confidence", "<f4"),
        ("semantic", "<i4"),
        ("instance", "<i4"),
    ]
)
_PLY_TYPES = {"<f4": "float", "|u1": "uchar", "<i4": "int"}


def ply_header(num_points: int, count_width: int | None = None, comment: str = "written by pano3d") -> bytes:
    """Binary PLY header of `VERTEX_DTYPE` vertices. count_width: write the vertex count zero-padded
    to this many digits, so that a streaming writer can patch it in place (same header length)."""
    count = f"{num_points}" if count_width is None else f"{num_points:0{count_width}d}"
    lines = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment {comment}",
        f"element vertex {count}",
    ]
    lines += [f"property {_PLY_TYPES[VERTEX_DTYPE[name].str]} {name}" for name in VERTEX_DTYPE.names]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_ply(path: str | Path, cloud: PointCloud) -> None:
    vertices = np.empty(len(cloud), VERTEX_DTYPE)
    for axis, name in enumerate("xyz"):
        vertices[name] = cloud.xyz[:, axis]
    for channel, name in enumerate(("red", "green", "blue")):
        vertices[name] = cloud.rgb[:, channel]
    vertices["confidence"] = cloud.confidence
    vertices["semantic"] = cloud.semantic
    vertices["instance"] = cloud.instance
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(ply_header(len(cloud)))
        handle.write(vertices.tobytes())
