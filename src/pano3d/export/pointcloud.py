"""Flat point clouds from a `Prediction`: confidence filtering, voxel downsampling, subsampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pano3d.prediction import Prediction, kept_points


@dataclass
class PointCloud:
    """P points: xyz (P, 3) float32, rgb (P, 3) uint8, confidence (P,) float32, semantic (P,) int32
    (-1 none), instance (P,) int32 (0 none), source_index (P,) int64 = flat index into the
    prediction's (N, H, W) pixel grid of the point (of one representative point per voxel)."""

    xyz: np.ndarray
    rgb: np.ndarray
    confidence: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    source_index: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def take(self, index: np.ndarray) -> PointCloud:
        return PointCloud(
            self.xyz[index],
            self.rgb[index],
            self.confidence[index],
            self.semantic[index],
            self.instance[index],
            self.source_index[index],
        )


def valid_points(prediction: Prediction, min_confidence: float) -> np.ndarray:
    """(N, H, W) bool: finite points with confidence >= min_confidence (confidence 0 marks a point
    dropped at prediction time, non-finite or far from the scene: never exported)."""
    return kept_points(prediction.points, prediction.confidence, min_confidence)


def panoptic_semantic(prediction: Prediction) -> np.ndarray:
    """(N, H, W) int32: the class of each pixel's segment, -1 where it is in none (void).

    The point cloud carries this labelling, so that its `semantic` and `instance` fields and
    segments.json tell one story. `prediction.semantic` (semantic/ PNGs, predictions.npz) is the
    per-pixel semantic segmentation, which labels every pixel and is what 2D mIoU scores."""
    top = max([s.id for s in prediction.segments], default=0)
    lookup = np.full(top + 1, -1, np.int32)
    for segment in prediction.segments:
        lookup[segment.id] = segment.class_id
    instance = np.asarray(prediction.instance)
    known = (instance > 0) & (instance <= top)
    return np.where(known, lookup[np.where(known, instance, 0)], -1).astype(np.int32)


def point_cloud(prediction: Prediction, min_confidence: float) -> PointCloud:
    """Every valid pixel of every frame as one point, in frame then row-major pixel order, with the
    panoptic labelling (`panoptic_semantic`)."""
    valid = valid_points(prediction, min_confidence)
    return PointCloud(
        xyz=prediction.points[valid].astype(np.float32),
        rgb=prediction.images[valid],
        confidence=prediction.confidence[valid].astype(np.float32),
        semantic=panoptic_semantic(prediction)[valid],
        instance=prediction.instance[valid].astype(np.int32),
        source_index=np.flatnonzero(valid.ravel()).astype(np.int64),
    )


def majority_per_group(group: np.ndarray, labels: np.ndarray, num_groups: int) -> np.ndarray:
    """Most frequent label in each group (ties -> smallest label): group (P,) in [0, G) -> (G,)."""
    offset = int(labels.min(initial=0))
    span = int(labels.max(initial=0)) - offset + 1
    pair = group.astype(np.int64) * span + (labels.astype(np.int64) - offset)
    unique_pairs, counts = np.unique(pair, return_counts=True)
    pair_group, pair_label = unique_pairs // span, unique_pairs % span + offset
    order = np.lexsort((pair_label, -counts, pair_group))
    first = np.ones(len(order), bool)
    first[1:] = pair_group[order][1:] != pair_group[order][:-1]
    result = np.zeros(num_groups, labels.dtype)
    result[pair_group[order][first]] = pair_label[order][first]
    return result


def voxel_downsample(cloud: PointCloud, voxel_size: float) -> PointCloud:
    """One point per occupied voxel: mean position / colour / confidence, majority labels."""
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    if len(cloud) == 0:
        return cloud
    coords = np.floor(cloud.xyz.astype(np.float64) / voxel_size).astype(np.int64)
    coords -= coords.min(axis=0)
    dims = coords.max(axis=0) + 1
    key = (coords[:, 0] * dims[1] + coords[:, 1]) * dims[2] + coords[:, 2]
    _, first, group = np.unique(key, return_index=True, return_inverse=True)
    group = group.ravel()
    count = np.bincount(group).astype(np.float64)

    def mean(values: np.ndarray) -> np.ndarray:
        return (
            np.stack([np.bincount(group, weights=values[:, c]) for c in range(values.shape[1])], 1)
            / count[:, None]
        )

    return PointCloud(
        xyz=mean(cloud.xyz.astype(np.float64)).astype(np.float32),
        rgb=np.round(mean(cloud.rgb.astype(np.float64))).astype(np.uint8),
        confidence=(np.bincount(group, weights=cloud.confidence) / count).astype(np.float32),
        semantic=majority_per_group(group, cloud.semantic, len(first)),
        instance=majority_per_group(group, cloud.instance, len(first)),
        source_index=cloud.source_index[first],
    )


def subsample(cloud: PointCloud, max_points: int, seed: int = 0) -> PointCloud:
    """At most `max_points` points, chosen uniformly at random (seeded), in their original order."""
    if len(cloud) <= max_points:
        return cloud
    chosen = np.sort(np.random.default_rng(seed).choice(len(cloud), size=max_points, replace=False))
    return cloud.take(chosen)
