"""COLMAP's binary model (cameras.bin, images.bin, points3D.bin), little-endian, as documented in
COLMAP's "Output format" page; and a reader of the same layout (for checks without pycolmap).

cameras.bin:  u64 count; per camera i32 id, i32 model id (PINHOLE = 1), u64 width, u64 height,
              f64 params[4] (fx fy cx cy).
images.bin:   u64 count; per image i32 id, f64 qw qx qy qz, f64 tx ty tz, i32 camera id, the name
              as bytes + NUL, u64 number of 2D points, then per 2D point f64 x, f64 y, i64 point3D
              id (-1: none).
points3D.bin: u64 count; per point u64 id, f64 x y z, u8 r g b, f64 error, u64 track length, then
              per track element i32 image id, i32 point2D index.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PINHOLE = 1
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("point3D_id", "<i8")])
_POINT_HEAD = np.dtype(
    [("id", "<u8"), ("xyz", "<f8", 3), ("rgb", "u1", 3), ("error", "<f8"), ("track_length", "<u8")]
)
_TRACK = np.dtype([("image_id", "<i4"), ("point2D_idx", "<i4")])


@dataclass
class ColmapModel:
    """N images (one PINHOLE camera each, ids 1..N), P points (ids 1..P), M observations.

    params (N, 4) fx fy cx cy in COLMAP pixels; qvec (N, 4) w x y z and tvec (N, 3) world-to-camera;
    names (N,); xyz (P, 3), rgb (P, 3) uint8, error (P,) mean reprojection error of the track.
    Observations sorted by image, then point: obs_image (M,) 0-based image, obs_point (M,) 0-based
    point, obs_xy (M, 2) COLMAP pixel coordinates; an observation's point2D index is its rank
    within its image."""

    width: int
    height: int
    params: np.ndarray
    qvec: np.ndarray
    tvec: np.ndarray
    names: list[str]
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    obs_image: np.ndarray
    obs_point: np.ndarray
    obs_xy: np.ndarray

    def image_blocks(self) -> np.ndarray:
        """(N + 1,) start of each image's observations (they are sorted by image)."""
        return np.searchsorted(self.obs_image, np.arange(len(self.names) + 1))

    def point2d_index(self) -> np.ndarray:
        """(M,) each observation's index in its image's 2D point list."""
        starts = self.image_blocks()
        return np.arange(len(self.obs_image)) - starts[self.obs_image]


def _variable_records(heads: np.ndarray, items: np.ndarray, owner: np.ndarray) -> bytes:
    """One record per head (structured (R,)) followed by its items (structured (M,), `owner` (M,)
    sorted: the head index of each item), as one buffer."""
    head_bytes = heads.view(np.uint8).reshape(len(heads), heads.dtype.itemsize)
    item_bytes = items.view(np.uint8).reshape(len(items), items.dtype.itemsize)
    counts = np.bincount(owner, minlength=len(heads))
    sizes = heads.dtype.itemsize + counts * items.dtype.itemsize
    starts = (np.cumsum(sizes) - sizes).astype(np.int64)
    buffer = np.empty(int(sizes.sum()), np.uint8)
    buffer[starts[:, None] + np.arange(heads.dtype.itemsize)] = head_bytes
    rank = np.arange(len(owner)) - (np.cumsum(counts) - counts)[owner]
    item_starts = starts[owner] + heads.dtype.itemsize + rank * items.dtype.itemsize
    buffer[item_starts[:, None] + np.arange(items.dtype.itemsize)] = item_bytes
    return buffer.tobytes()


def write_binary(model: ColmapModel, folder: Path) -> None:
    """cameras.bin, images.bin and points3D.bin of `model` into `folder`."""
    with open(folder / "cameras.bin", "wb") as out:
        out.write(struct.pack("<Q", len(model.names)))
        for i, params in enumerate(model.params, start=1):
            out.write(struct.pack("<iiQQ", i, PINHOLE, model.width, model.height))
            out.write(np.asarray(params, "<f8").tobytes())
    point2d = np.empty(len(model.obs_point), _POINT2D)
    point2d["x"], point2d["y"] = model.obs_xy[:, 0], model.obs_xy[:, 1]
    point2d["point3D_id"] = model.obs_point + 1
    starts = model.image_blocks()
    with open(folder / "images.bin", "wb") as out:
        out.write(struct.pack("<Q", len(model.names)))
        for i, name in enumerate(model.names):
            out.write(struct.pack("<i", i + 1))
            out.write(np.concatenate([model.qvec[i], model.tvec[i]]).astype("<f8").tobytes())
            out.write(struct.pack("<i", i + 1) + name.encode("utf-8") + b"\0")
            rows = point2d[starts[i] : starts[i + 1]]
            out.write(struct.pack("<Q", len(rows)) + rows.tobytes())
    heads = np.zeros(len(model.xyz), _POINT_HEAD)
    heads["id"] = np.arange(1, len(model.xyz) + 1)
    heads["xyz"], heads["rgb"], heads["error"] = model.xyz, model.rgb, model.error
    heads["track_length"] = np.bincount(model.obs_point, minlength=len(model.xyz))
    by_point = np.argsort(model.obs_point, kind="stable")
    track = np.empty(len(by_point), _TRACK)
    track["image_id"] = model.obs_image[by_point] + 1
    track["point2D_idx"] = model.point2d_index()[by_point]
    with open(folder / "points3D.bin", "wb") as out:
        out.write(struct.pack("<Q", len(model.xyz)))
        out.write(_variable_records(heads, track, model.obs_point[by_point]))


def read_binary(folder: Path) -> dict:
    """{"cameras": {id: (model, w, h, params)}, "images": {id: dict}, "points": {id: dict}}."""
    cameras, images, points = {}, {}, {}
    data = (folder / "cameras.bin").read_bytes()
    offset = 8
    for _ in range(struct.unpack_from("<Q", data)[0]):
        cam_id, model_id, w, h = struct.unpack_from("<iiQQ", data, offset)
        offset += 24
        cameras[cam_id] = (model_id, w, h, np.frombuffer(data, "<f8", 4, offset).copy())
        offset += 32
    data = (folder / "images.bin").read_bytes()
    offset = 8
    for _ in range(struct.unpack_from("<Q", data)[0]):
        (image_id,) = struct.unpack_from("<i", data, offset)
        pose = np.frombuffer(data, "<f8", 7, offset + 4).copy()
        (cam_id,) = struct.unpack_from("<i", data, offset + 60)
        end = data.index(b"\0", offset + 64)
        name = data[offset + 64 : end].decode("utf-8")
        (count,) = struct.unpack_from("<Q", data, end + 1)
        rows = np.frombuffer(data, _POINT2D, count, end + 9).copy()
        offset = end + 9 + count * _POINT2D.itemsize
        images[image_id] = {
            "qvec": pose[:4], "tvec": pose[4:], "camera_id": cam_id, "name": name, "points2D": rows,
        }  # fmt: skip
    data = (folder / "points3D.bin").read_bytes()
    offset = 8
    for _ in range(struct.unpack_from("<Q", data)[0]):
        head = np.frombuffer(data, _POINT_HEAD, 1, offset)[0]
        offset += _POINT_HEAD.itemsize
        track = np.frombuffer(data, _TRACK, int(head["track_length"]), offset).copy()
        offset += track.nbytes
        points[int(head["id"])] = {
            "xyz": head["xyz"].copy(), "rgb": head["rgb"].copy(), "error": float(head["error"]),
            "track": track,
        }  # fmt: skip
    return {"cameras": cameras, "images": images, "points": points}
