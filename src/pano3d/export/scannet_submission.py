"""ScanNet benchmark submission files from per-vertex predictions.

* semantic: `<out>/<scene>.txt`, one benchmark label id per mesh vertex, one per line.
* instance: `<out>/<scene>.txt` with lines `pred_mask/<scene>_<iii>.txt <label id> <confidence>`,
  and each `pred_mask/<scene>_<iii>.txt` one 0/1 per vertex (the official format).

Label ids are benchmark ids (e.g. NYU40 ids for ScanNet20): pass `label_ids[c]` for class index c.
`vertex_predictions` transfers a point cloud's labels to mesh vertices by nearest neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pano3d.errors import UserError
from pano3d.export.pointcloud import PointCloud, majority_per_group
from pano3d.prediction import Segment


@dataclass
class VertexPredictions:
    """semantic (V,) class index (-1 none), instance (V,) segment id (0 none)."""

    semantic: np.ndarray
    instance: np.ndarray


def vertex_predictions(cloud: PointCloud, vertices: np.ndarray, neighbours: int = 5) -> VertexPredictions:
    """Majority label of the `neighbours` nearest points of each vertex (V, 3)."""
    if len(cloud) == 0:
        raise UserError("the point cloud is empty after confidence filtering; lower --min-confidence")
    k = min(neighbours, len(cloud))
    _, nearest = cKDTree(cloud.xyz).query(np.asarray(vertices, np.float64), k=k)
    nearest = nearest.reshape(len(vertices), k)
    group = np.repeat(np.arange(len(vertices)), k)
    return VertexPredictions(
        semantic=majority_per_group(group, cloud.semantic[nearest.ravel()], len(vertices)),
        instance=majority_per_group(group, cloud.instance[nearest.ravel()], len(vertices)),
    )


def _digit_lines(mask: np.ndarray) -> bytes:
    """(V,) bool -> b"0\n1\n..." (one 0/1 per line), without a Python loop over vertices."""
    text = np.empty((len(mask), 2), np.uint8)
    text[:, 0] = np.where(mask, ord("1"), ord("0"))
    text[:, 1] = ord("\n")
    return text.tobytes()


def _label_id(class_index: int, label_ids: np.ndarray) -> int:
    if not 0 <= class_index < len(label_ids):
        raise UserError(f"class index {class_index} has no benchmark label id ({len(label_ids)} given)")
    return int(label_ids[class_index])


def write_semantic_submission(
    out_dir: str | Path, scene: str, vertex_semantic: np.ndarray, label_ids: np.ndarray, none_id: int = 0
) -> Path:
    """vertex_semantic (V,) class index (-1 -> `none_id`) -> `<out_dir>/<scene>.txt`."""
    label_ids = np.asarray(label_ids, np.int64)
    ids = np.where(vertex_semantic < 0, none_id, label_ids[np.clip(vertex_semantic, 0, len(label_ids) - 1)])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{scene}.txt"
    path.write_text("\n".join(str(int(v)) for v in ids) + "\n", encoding="utf-8")
    return path


def write_instance_submission(
    out_dir: str | Path,
    scene: str,
    vertex_instance: np.ndarray,
    segments: list[Segment],
    label_ids: np.ndarray,
    things_only: bool = True,
) -> Path:
    """One mask per segment with at least one vertex (things only unless told otherwise)."""
    label_ids = np.asarray(label_ids, np.int64)
    out = Path(out_dir)
    (out / "pred_mask").mkdir(parents=True, exist_ok=True)
    lines = []
    for segment in segments:
        if things_only and not segment.is_thing:
            continue
        mask = vertex_instance == segment.id
        if not mask.any():
            continue
        name = f"pred_mask/{scene}_{len(lines):03d}.txt"
        (out / name).write_bytes(_digit_lines(mask))
        lines.append(f"{name} {_label_id(segment.class_id, label_ids)} {segment.score:.4f}")
    path = out / f"{scene}.txt"
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def write_scannet_submission(
    out_dir: str | Path,
    scene: str,
    cloud: PointCloud,
    segments: list[Segment],
    vertices: np.ndarray,
    label_ids: np.ndarray,
    neighbours: int = 5,
) -> tuple[Path, Path]:
    """Both submissions for one scene's mesh vertices (V, 3), in the world frame of the cloud
    (align the prediction to the mesh first): `<out>/semantic/<scene>.txt` and
    `<out>/instance/<scene>.txt` + `<out>/instance/pred_mask/`. Returns the two scene files."""
    vertex = vertex_predictions(cloud, vertices, neighbours)
    out = Path(out_dir)
    semantic_path = write_semantic_submission(out / "semantic", scene, vertex.semantic, label_ids)
    instance_path = write_instance_submission(out / "instance", scene, vertex.instance, segments, label_ids)
    return semantic_path, instance_path
