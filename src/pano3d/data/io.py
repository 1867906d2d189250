"""Validated readers and writers of the per-frame files of a scene folder (PNG, 4x4 text, PLY).

Every reader raises `UserError` naming the file when it is missing, unreadable or malformed, so the
dataset readers (synthetic and real) can report bad data in one line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from pano3d.errors import UserError

DEPTH_SCALE = 1000.0  # depth PNGs hold millimetres, like ScanNet


def _open_image(path: Path) -> Image.Image:
    if not path.is_file():
        raise UserError(f"missing file {path}; the scene folder is incomplete (regenerate or re-export it)")
    try:
        image = Image.open(path)
        image.load()
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise UserError(f"cannot decode image {path} ({exc}); the file is corrupt, replace it") from None
    return image


def read_rgb(path: str | Path) -> np.ndarray:
    """8-bit colour image -> (H, W, 3) uint8."""
    image = _open_image(Path(path))
    if image.mode not in ("RGB", "RGBA", "L", "P"):
        raise UserError(f"{path}: expected an 8-bit colour image, got mode {image.mode}")
    return np.asarray(image.convert("RGB"))


def read_uint_png(path: str | Path) -> np.ndarray:
    """Single-channel 8- or 16-bit PNG -> (H, W) int64 (depth in mm, label or instance ids)."""
    image = _open_image(Path(path))
    if image.mode not in ("L", "I;16", "I;16B", "I;16L", "I", "P"):
        raise UserError(f"{path}: expected a single-channel 8/16-bit PNG, got mode {image.mode}")
    array = np.asarray(image).astype(np.int64)
    if array.ndim != 2 or array.min(initial=0) < 0 or array.max(initial=0) > 65535:
        raise UserError(f"{path}: expected one channel of values in [0, 65535]")
    return array


def read_depth_png(path: str | Path, scale: float = DEPTH_SCALE) -> np.ndarray:
    """uint16 depth PNG in 1/scale metres (0 = invalid) -> (H, W) float32 metres."""
    return (read_uint_png(path) / scale).astype(np.float32)


def read_matrix_txt(
    path: str | Path, shape: tuple[int, int] | None = (4, 4), allow_nonfinite: bool = False
) -> np.ndarray:
    """Whitespace-separated matrix text file (ScanNet pose / intrinsic) -> float64 array of `shape`
    (None: a 3x3 or a 4x4 matrix). Non-finite values (lost tracking) are an error unless allowed."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"missing file {path}; the scene folder is incomplete (regenerate or re-export it)")
    wanted = "3x3 or 4x4" if shape is None else f"{shape[0]}x{shape[1]}"
    try:
        values = [float(v) for v in path.read_text(encoding="utf-8").split()]
    except (ValueError, UnicodeDecodeError):
        raise UserError(f"{path}: expected {wanted} numbers separated by spaces") from None
    sizes = {9: (3, 3), 16: (4, 4)} if shape is None else {shape[0] * shape[1]: shape}
    if len(values) not in sizes:
        counts = " or ".join(str(n) for n in sizes)
        raise UserError(f"{path}: expected {counts} numbers ({wanted}), got {len(values)}")
    matrix = np.array(values, dtype=np.float64).reshape(sizes[len(values)])
    if not allow_nonfinite and not np.isfinite(matrix).all():
        raise UserError(
            f"{path}: contains non-finite values (nan / inf); ScanNet marks lost tracking this way"
        )
    return matrix


def write_matrix_txt(path: str | Path, matrix: np.ndarray) -> None:
    rows = [" ".join(f"{v:.9g}" for v in row) for row in np.asarray(matrix, dtype=np.float64)]
    Path(path).write_text("\n".join(rows) + "\n", encoding="utf-8")


def write_png(path: str | Path, array: np.ndarray) -> None:
    """(H, W, 3) uint8 colour or (H, W) uint8 / uint16 single channel -> lossless PNG."""
    Image.fromarray(array).save(path, format="PNG", compress_level=3)


def write_jpeg(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    Image.fromarray(rgb).save(path, format="JPEG", quality=quality)


_PLY_TYPES = {
    "char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2", "ushort": "u2", "int16": "i2",
    "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4", "uint32": "u4", "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}  # fmt: skip


def write_ply(path: str | Path, vertex_fields: dict[str, np.ndarray], faces: np.ndarray) -> None:
    """Binary little-endian PLY with scalar vertex properties (in the given order) and triangles."""
    names = {
        "f4": "float",
        "u1": "uchar",
        "u2": "ushort",
        "i4": "int",
        "u4": "uint",
        "f8": "double",
        "i2": "short",
    }
    n = len(next(iter(vertex_fields.values())))
    dtype = np.dtype([(k, "<" + np.asarray(v).dtype.str[1:]) for k, v in vertex_fields.items()])
    vertices = np.empty(n, dtype=dtype)
    for key, value in vertex_fields.items():
        vertices[key] = value
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {names[dtype[k].str[1:]]} {k}" for k in vertex_fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    face_dtype = np.dtype([("count", "u1"), ("index", "<i4", (3,))])
    face_records = np.empty(len(faces), dtype=face_dtype)
    face_records["count"] = 3
    face_records["index"] = faces
    with open(path, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        handle.write(vertices.tobytes())
        handle.write(face_records.tobytes())


def read_ply(path: str | Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Binary little-endian PLY with scalar vertex properties and triangle faces (ScanNet meshes too).

    Returns (vertex property name -> (V,) array, faces (T, 3) int64).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"missing mesh {path}; the scene folder is incomplete")
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise UserError(f"{path}: not a PLY file (no 'ply' / 'end_header')")
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise UserError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for line in lines:
        words = line.split()
        if words[:1] == ["element"]:
            elements.append((words[1], int(words[2]), []))
        elif words[:1] == ["property"] and elements:
            elements[-1][2].append(tuple(words[1:]))
    offset = end + len(b"end_header\n")
    vertex_fields: dict[str, np.ndarray] = {}
    faces = np.zeros((0, 3), dtype=np.int64)
    try:
        for name, count, props in elements:
            if name == "vertex":
                dtype = np.dtype([(p[-1], "<" + _PLY_TYPES[p[0]]) for p in props])
                array = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
                vertex_fields = {k: array[k].copy() for k in dtype.names}
                offset += dtype.itemsize * count
            elif name == "face":
                ((_, count_type, index_type, _),) = props
                record = np.dtype(
                    [("count", "<" + _PLY_TYPES[count_type]), ("index", "<" + _PLY_TYPES[index_type], (3,))]
                )
                array = np.frombuffer(data, dtype=record, count=count, offset=offset)
                if count and (array["count"] != 3).any():
                    raise UserError(f"{path}: only triangle faces are supported")
                faces = array["index"].astype(np.int64)
                offset += record.itemsize * count
            else:
                raise UserError(f"{path}: unsupported PLY element {name!r}")
    except (ValueError, KeyError):
        raise UserError(f"{path}: truncated or malformed PLY data") from None
    if not {"x", "y", "z"} <= set(vertex_fields):
        raise UserError(f"{path}: PLY has no x / y / z vertex properties")
    if len(faces) and (faces.max() >= len(vertex_fields["x"]) or faces.min() < 0):
        raise UserError(f"{path}: face indices out of range")
    return vertex_fields, faces
