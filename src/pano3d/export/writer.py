"""Write a prediction's whole output folder (docs/outputs.md), atomically.

Everything is built in a temporary folder next to OUT and renamed onto it at the end: a crash or
Ctrl-C leaves the previous OUT (or nothing), never a mix of old and new files.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pano3d.errors import UserError
from pano3d.export.colmap import write_colmap
from pano3d.export.colors import instance_colors, semantic_colors
from pano3d.export.frustums import default_frustum_depth
from pano3d.export.glb import write_scene_glbs
from pano3d.export.html_viewer import DEFAULT_MAX_POINTS, QueryRelevance, viewer_html
from pano3d.export.label_images import write_label_images
from pano3d.export.names import frame_file_stems
from pano3d.export.ply import write_ply
from pano3d.export.pointcloud import PointCloud, point_cloud, subsample, voxel_downsample
from pano3d.export.segments import coco_panoptic_document, segments_document, segments_for_cloud, write_json
from pano3d.prediction import NPZ_NAME, Prediction, resolve_min_confidence
from pano3d.utils.atomic import atomic_dir, atomic_write_text, check_replaceable_dir

# every top-level name `write_outputs` (or `predict --stream`) writes: anything else in an earlier
# output is the user's, and replacing the folder needs `overwrite`
OUTPUT_NAMES = frozenset(
    {
        "points.ply", NPZ_NAME, "segments.json", "panoptic.json", "viewer.html", "colmap",
        "scene_rgb.glb", "scene_semantic.glb", "scene_instance.glb",
        "semantic", "instance", "panoptic", "overlay", "frames", "meta.json", "queries.npz",
    }
)  # fmt: skip


@dataclass
class ExportOptions:
    """What to write. The point cloud (PLY, GLB, viewer, COLMAP points, segment extents) keeps
    points with confidence >= min_confidence (None: the prediction's own `min_confidence`),
    optionally one per voxel of `voxel_size`."""

    min_confidence: float | None = None
    voxel_size: float | None = None
    glb_max_points: int = 1_000_000
    viewer_max_points: int = DEFAULT_MAX_POINTS
    colmap_max_points: int = 100_000
    label_images: bool = True
    glb: bool = True
    colmap: bool = True
    viewer: bool = True
    title: str = "pano3d"
    query_texts: list[str] = field(default_factory=list)
    query_text_embeddings: np.ndarray | None = None  # (T, D), one row per query text
    seed: int = 0
    overwrite: bool = False  # replace an earlier output even if it holds files we did not write

    def validate(self) -> None:
        if self.voxel_size is not None and not self.voxel_size > 0:
            raise UserError(f"--voxel-size must be positive (metres, e.g. 0.02), got {self.voxel_size}")
        for name in ("glb_max_points", "viewer_max_points", "colmap_max_points"):
            if getattr(self, name) < 1:
                raise UserError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.query_text_embeddings is not None and len(self.query_text_embeddings) != len(
            self.query_texts
        ):
            raise UserError(
                f"{len(self.query_texts)} query texts but {len(self.query_text_embeddings)} text embeddings"
            )


def min_confidence(prediction: Prediction, options: ExportOptions) -> float:
    """The export threshold: `resolve_min_confidence(options', prediction's)`."""
    return resolve_min_confidence(options.min_confidence, prediction.min_confidence)


def exported_point_cloud(prediction: Prediction, options: ExportOptions) -> PointCloud:
    cloud = point_cloud(prediction, min_confidence(prediction, options))
    if options.voxel_size:
        cloud = voxel_downsample(cloud, options.voxel_size)
    return cloud


def _viewer_queries(
    prediction: Prediction, cloud: PointCloud, options: ExportOptions, relevance: np.ndarray | None
) -> list[QueryRelevance]:
    if relevance is None:
        if not options.query_texts or options.query_text_embeddings is None or not prediction.has_queries:
            return []
        relevance = prediction.relevance(options.query_text_embeddings)
    if len(relevance) != len(options.query_texts):
        raise ValueError(f"{len(options.query_texts)} query texts for {len(relevance)} relevance maps")
    flat = relevance.reshape(relevance.shape[0], -1)[:, cloud.source_index]
    return [QueryRelevance(text, values) for text, values in zip(options.query_texts, flat)]


def viewer_page(
    prediction: Prediction,
    options: ExportOptions,
    relevance: np.ndarray | None = None,
    cloud: PointCloud | None = None,
) -> str:
    """The viewer.html text for `prediction`, with one query mode per `options.query_texts`.

    relevance: (T, N, H, W) for those texts when already computed, else computed from
    `options.query_text_embeddings`. cloud: `exported_point_cloud(prediction, options)` when the
    caller already has it.
    """
    cloud = exported_point_cloud(prediction, options) if cloud is None else cloud
    small = subsample(cloud, options.viewer_max_points, options.seed)
    return viewer_html(
        prediction, small, options.title, _viewer_queries(prediction, small, options, relevance)
    )


def write_viewer_file(
    prediction: Prediction,
    path: str | Path,
    options: ExportOptions | None = None,
    relevance: np.ndarray | None = None,
) -> Path:
    """(Re)write only a viewer page, atomically (e.g. `pano3d query` adding relevance modes)."""
    path = Path(path)
    options = options or ExportOptions()
    options.validate()
    atomic_write_text(path, viewer_page(prediction, options, relevance))
    return path


def write_outputs(prediction: Prediction, out_dir: str | Path, options: ExportOptions | None = None) -> Path:
    """Write every output file of `prediction` into `out_dir` (replaced as a whole); returns it."""
    options = options or ExportOptions()
    options.validate()
    out_dir = Path(out_dir)
    check_replaceable_dir(  # before any work
        out_dir, (NPZ_NAME,), "a 'pano3d predict' output", ours=OUTPUT_NAMES, overwrite=options.overwrite
    )
    stems = frame_file_stems(prediction.frame_names)
    cloud = exported_point_cloud(prediction, options)
    segments = segments_for_cloud(prediction, cloud)
    prediction = dataclasses.replace(
        prediction, segments=segments, min_confidence=min_confidence(prediction, options)
    )
    with atomic_dir(out_dir) as tmp:
        write_ply(tmp / "points.ply", cloud)
        np.savez(tmp / NPZ_NAME, **prediction.to_npz_arrays())
        encoding = "none"
        if options.label_images:
            encoding = write_label_images(prediction, tmp, stems)
            write_json(tmp / "panoptic.json", coco_panoptic_document(prediction, stems))
        write_json(
            tmp / "segments.json",
            segments_document(prediction, segments, prediction.min_confidence, encoding),
        )
        if options.glb:
            small = subsample(cloud, options.glb_max_points, options.seed)
            depth = default_frustum_depth(small.xyz, prediction.camera_poses)
            size = prediction.images.shape[1:3]
            colorings = {
                "scene_rgb.glb": small.rgb,
                "scene_semantic.glb": semantic_colors(small.semantic),
                "scene_instance.glb": instance_colors(small.instance),
            }
            write_scene_glbs(
                tmp, small.xyz, colorings, prediction.camera_poses, prediction.intrinsics, size, depth
            )
        if options.colmap:
            write_colmap(prediction, tmp, stems, subsample(cloud, options.colmap_max_points, options.seed))
        if options.viewer:
            (tmp / "viewer.html").write_text(viewer_page(prediction, options, cloud=cloud), encoding="utf-8")
    return out_dir
