"""Benchmark protocols over arrays: UNITE mesh protocol, IGGT voxel / depth protocol, scene PQ.

Each `*_scene` function returns a JSON-ready dict of *sufficient statistics* for one scene (confusion
matrices, voxel counts, instance match lists, per-frame depth values, per-scene PQ); `pano3d.eval.report`
turns any collection of them into metrics, so sharded runs merge to exactly the numbers of one run.

UNITE mesh protocol (GT depth and poses; semantics independent of predicted geometry):
1. Lift the valid pixels (GT depth > 0) of every frame to world points with GT depth, intrinsics, poses.
2. Average the per-pixel values (class probabilities, or each query's mask probability) in voxels of
   `downsample_voxel` m (our reading of UNITE's "downsample and aggregate in a local neighbourhood").
3. For each GT mesh vertex take the k nearest downsampled points (scipy cKDTree) and interpolate with
   inverse-distance weights 1 / (d + 1e-6); vertices whose nearest point is farther than `max_distance`
   (default: no limit) stay unlabelled.
4. Semantics: arg-max class per vertex -> ScanNet confusion -> mIoU3D / mAcc3D. Instances (k = 5): each
   vertex goes to the query with the highest interpolated mask probability if it is >= `mask_threshold`
   (winner takes all); each query's vertices form its mask, scored by its query score -> class-agnostic
   AP / AP50 / AP25 with the ScanNet AP code (and class-aware AP when query classes are given).
   `lift="predicted"` (our variant, not UNITE's): step 1 uses the prediction's own points after the IGGT
   Sim(3) alignment (at the pixels with GT depth), so the mesh metrics see the predicted geometry.
IGGT protocol: per-view depth (per-frame median scale) and MVD (one scale per sequence) with IGGT's GT
cut (99th percentile of the whole map) and non-finite rules by default (`pano3d.eval.depth`), 2D mIoU / mAcc,
matched-instance mIoU / mAcc (`pano3d.eval.matched_instances`), and voxel 3D mIoU of the predicted points
after Sim(3) (Umeyama) alignment to the GT-depth points at the same pixels.
Cameras: relative rotation / translation-direction errors over all frame pairs (RRA / RTA, AUC@30),
ATE after a Sim(3) alignment of the camera centres and focal error (`pano3d.eval.cameras`).
PQ: scene panoptic quality over all frames (panoptic-lifting rules, `panoptic_quality.py`; `PqOptions` selects
its float32 / predicted-class-0 variants).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pano3d.eval.cameras import camera_scene
from pano3d.eval.confidence import confidence_ranking
from pano3d.eval.depth import multi_view_depth_metrics, per_view_depth_metrics
from pano3d.eval.instance_ap import InstanceEvalSpec, match_scene
from pano3d.eval.matched_instances import matched_instances, per_frame_matched_instances
from pano3d.eval.panoptic_quality import scene_panoptic_quality
from pano3d.eval.scene import SceneGroundTruth, ScenePrediction, depth_at_resolution
from pano3d.eval.semantic import confusion_matrix, labels_to_index
from pano3d.eval.voxel import unique_rows, voxel_counts
from pano3d.geometry.alignment import umeyama_alignment
from pano3d.geometry.arrays import lift_depth, nearest_resize

UNLABELLED = np.iinfo(np.int64).min  # vertex label outside every class set: counted in the "unknown" column


@dataclass
class UniteOptions:
    k_semantic: int = 5
    k_instance: int = 5
    downsample_voxel: float | None = 0.02
    max_distance: float | None = None
    mask_threshold: float = 0.5
    min_region_size: int = 100
    channel_chunk: int = 16
    lift: str = "gt"  # "gt": UNITE (GT depth and poses); "predicted": the aligned predicted points


@dataclass
class IggtOptions:
    voxel_size: float = 0.1
    min_confidence: float | None = None
    min_points_per_voxel: int = 1
    align: bool = True
    max_align_points: int = 200_000
    gt_percentile_cut: float | None = 99.0  # IGGT's demo loader; None = no cut
    percentile_over: str = "map"  # "map": IGGT (whole map, invalid zeros included); "valid": valid pixels
    nonfinite: str = "iggt"  # "iggt": IGGT's NaN / inf rules; "strict": our deviation (eval/depth.py)


@dataclass
class PqOptions:
    robust: float = 0.005
    float32_areas: bool = False  # True: panoptic-lifting's stock float32 divisions
    pred_void_as_stuff: bool = False  # True: predicted void is a stuff class (panoptic-lifting's class 0)


class _LiftedPixels:
    """GT-depth lifting of an (h, w) grid, voxel grouping and kNN interpolation weights to the mesh."""

    def __init__(
        self, gt: SceneGroundTruth, size: tuple[int, int], voxel: float | None, k: int, max_dist,
        points: np.ndarray | None = None,
    ):  # fmt: skip
        """points: (N, h, w, 3) world points in the GT frame to lift instead of the GT depth (any grid)."""
        depth, intrinsics = depth_at_resolution(gt, size)
        if points is None:
            all_points = lift_depth(depth, intrinsics, gt.poses)
        else:
            all_points = np.asarray(points, np.float64)
            if all_points.shape[1:3] != tuple(size):
                all_points = nearest_resize(all_points, size, axis=1)
        # invalid depth, or a frame without a valid pose (ScanNet marks those with -inf)
        self.valid = (depth > 0) & np.isfinite(all_points).all(axis=-1)  # (N, h, w)
        points = all_points[self.valid]  # (M, 3)
        vertices = np.asarray(gt.mesh_vertices, np.float64)
        if voxel:
            self.groups = unique_rows(np.floor(points / voxel).astype(np.int64))[1]
        else:
            self.groups = np.arange(len(points))
        self.order = np.argsort(self.groups, kind="stable")
        counts = np.bincount(self.groups)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.counts = counts.astype(np.float64)
        group_points = self._average(points)
        self.empty = len(group_points) == 0
        if self.empty:
            self.unlabelled = np.ones(len(vertices), bool)
            return
        tree = cKDTree(group_points)
        k = min(k, len(group_points))
        dist, idx = tree.query(vertices, k=k, workers=-1)
        dist, idx = dist.reshape(len(vertices), k), idx.reshape(len(vertices), k)
        weights = 1.0 / (dist + 1e-6)
        self.weights = (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)
        self.neighbours = idx
        self.unlabelled = np.zeros(len(vertices), bool) if max_dist is None else dist[:, 0] > max_dist

    def _average(self, values: np.ndarray) -> np.ndarray:
        if len(values) == 0:
            return np.zeros((0,) + values.shape[1:])
        sums = np.add.reduceat(values[self.order], self.starts, axis=0)
        counts = self.counts.astype(sums.dtype if sums.dtype.kind == "f" else np.float64)
        return sums / counts.reshape((-1,) + (1,) * (values.ndim - 1))

    def vertex_argmax(
        self, channel_values: Callable[[slice], np.ndarray], num_channels: int, chunk: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-vertex best channel (V,) and its interpolated value (V,); channel_values(s) -> (M, c)."""
        num_vertices = len(self.unlabelled)
        best = np.full(num_vertices, -1, np.int64)
        best_value = np.full(num_vertices, -np.inf)
        if self.empty:
            return best, best_value
        for start in range(0, num_channels, chunk):
            sl = slice(start, min(start + chunk, num_channels))
            grouped = self._average(np.asarray(channel_values(sl), np.float32))  # (U, c)
            at_vertices = np.zeros((num_vertices, grouped.shape[1]), np.float32)
            for j in range(self.neighbours.shape[1]):  # k passes avoid a (V, k, c) temporary
                at_vertices += self.weights[:, j, None] * grouped[self.neighbours[:, j]]
            local = at_vertices.argmax(axis=1)
            value = at_vertices[np.arange(num_vertices), local]
            better = value > best_value
            best[better] = local[better] + start
            best_value[better] = value[better]
        return best, best_value


def _require_mesh(gt: SceneGroundTruth) -> None:
    if gt.mesh_vertices is None or gt.vertex_semantic is None:
        raise ValueError(f"scene {gt.name}: the UNITE protocol needs a labelled GT mesh")


def unite_lift_points(gt: SceneGroundTruth, pred: ScenePrediction, opts: UniteOptions) -> np.ndarray | None:
    """None (GT lifting, UNITE) or, for `lift="predicted"`, the predicted points Sim(3)-aligned to GT."""
    if opts.lift == "gt":
        return None
    if opts.lift != "predicted":
        raise ValueError(f"unknown UNITE lift {opts.lift!r}; use gt or predicted")
    if pred.points is None:
        raise ValueError("UNITE with lift=predicted needs predicted points")
    return aligned_points(gt, pred, IggtOptions())[0]


def unite_semantic_confusion(
    gt: SceneGroundTruth, pred: ScenePrediction, opts: UniteOptions, points: np.ndarray | None = None
) -> np.ndarray:
    """(C, C + 1) confusion of the vertex labels obtained by lifting + kNN interpolation; `points`:
    `unite_lift_points`."""
    _require_mesh(gt)
    num_classes = len(gt.class_ids)
    if pred.class_probs is not None:
        values = np.asarray(pred.class_probs)
        size = values.shape[1:3]
    elif pred.semantic is not None:
        index = labels_to_index(pred.semantic, gt.class_ids)  # one-hot of the predicted class
        values = None
        size = index.shape[1:3]
    else:
        raise ValueError("UNITE semantics need class_probs or semantic predictions")
    lifted = _LiftedPixels(gt, size, opts.downsample_voxel, opts.k_semantic, opts.max_distance, points)

    def channels(sl: slice) -> np.ndarray:
        if values is not None:
            return values[..., sl][lifted.valid]
        idx = index[lifted.valid]
        return (idx[:, None] == np.arange(sl.start, sl.stop)[None, :]).astype(np.float64)

    best, _ = lifted.vertex_argmax(channels, num_classes, opts.channel_chunk)
    labelled = (best >= 0) & ~lifted.unlabelled
    vertex_pred = np.where(labelled, np.asarray(gt.class_ids)[np.maximum(best, 0)], UNLABELLED)
    return confusion_matrix(gt.vertex_semantic, vertex_pred, gt.class_ids)


def _vertex_instance_keys(gt: SceneGroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex GT instance rank (V,) (0 = none / stuff) and its class index (V,)."""
    sem = np.asarray(gt.vertex_semantic, np.int64)
    inst = np.asarray(gt.vertex_instance, np.int64)
    is_thing = np.isin(sem, gt.thing_ids) & (inst > 0)
    rank = np.zeros(len(sem), np.int64)
    if is_thing.any():
        _, inverse = np.unique(np.stack([sem[is_thing], inst[is_thing]], axis=1), axis=0, return_inverse=True)
        rank[is_thing] = inverse.reshape(-1) + 1
    return rank, labels_to_index(sem, gt.class_ids)


def unite_instance_stats(
    gt: SceneGroundTruth, pred: ScenePrediction, opts: UniteOptions, points: np.ndarray | None = None
) -> dict:
    """Instance match statistics on the mesh: {'agnostic': stats JSON, 'class_aware': stats JSON or None}."""
    _require_mesh(gt)
    if pred.mask_probs is None or pred.query_scores is None:
        raise ValueError("UNITE instances need mask_probs and query_scores")
    masks = np.asarray(pred.mask_probs)
    num_queries = masks.shape[0]
    lifted = _LiftedPixels(
        gt, masks.shape[2:4], opts.downsample_voxel, opts.k_instance, opts.max_distance, points
    )
    best, best_value = lifted.vertex_argmax(
        lambda sl: masks[sl][:, lifted.valid].T, num_queries, opts.channel_chunk
    )
    assigned = (best >= 0) & (best_value >= opts.mask_threshold) & ~lifted.unlabelled
    pred_masks = np.zeros((num_queries, len(best)), bool)
    pred_masks[best[assigned], np.flatnonzero(assigned)] = True
    scores = np.asarray(pred.query_scores, np.float64)
    rank, class_index = _vertex_instance_keys(gt)
    divisor = 10 ** len(str(max(int(rank.max(initial=0)), 1000)))
    agnostic_spec = InstanceEvalSpec(
        (1,), ("instance",), min_region_size=opts.min_region_size, label_divisor=divisor
    )
    gt_agnostic = np.where(rank > 0, divisor + rank, 0)
    result = {
        "agnostic": match_scene(
            gt_agnostic, pred_masks, np.ones(num_queries, np.int64), scores, agnostic_spec
        ).to_json(),
        "class_aware": None,
    }
    if pred.query_classes is not None:
        spec = class_aware_spec(gt, opts.min_region_size, divisor)
        gt_ids = np.where(rank > 0, (class_index + 1) * divisor + rank, 0)
        labels = labels_to_index(pred.query_classes, gt.class_ids) + 1
        result["class_aware"] = match_scene(gt_ids, pred_masks, labels, scores, spec).to_json()
    return result


def class_aware_spec(gt: SceneGroundTruth, min_region_size: int, divisor: int) -> InstanceEvalSpec:
    """Spec over the thing classes, ids = class index + 1 (so that index 0 is not read as 'none')."""
    things = set(gt.thing_ids)
    pairs = [(i + 1, n) for i, (c, n) in enumerate(zip(gt.class_ids, gt.class_names)) if c in things]
    return InstanceEvalSpec(
        tuple(p[0] for p in pairs),
        tuple(p[1] for p in pairs),
        min_region_size=min_region_size,
        label_divisor=divisor,
    )


def unite_scene(gt: SceneGroundTruth, pred: ScenePrediction, opts: UniteOptions | None = None) -> dict:
    """UNITE statistics of one scene: semantic confusion and instance match lists (when queries exist)."""
    opts = opts or UniteOptions()
    points = unite_lift_points(gt, pred, opts)
    out = {"semantic_confusion": unite_semantic_confusion(gt, pred, opts, points).tolist(), "instances": None}
    if pred.mask_probs is not None and pred.query_scores is not None:
        out["instances"] = unite_instance_stats(gt, pred, opts, points)
    return out


def _resize_to_gt(values: np.ndarray, gt: SceneGroundTruth) -> np.ndarray:
    return nearest_resize(np.asarray(values), gt.depth.shape[1:], axis=1)


def aligned_points(gt: SceneGroundTruth, pred: ScenePrediction, opts: IggtOptions) -> tuple[np.ndarray, dict]:
    """Predicted points (N, h, w, 3) mapped into the GT frame by Sim(3) on pixel correspondences."""
    points = np.asarray(pred.points, np.float64)
    if not opts.align:
        return points, {"scale": 1.0, "degenerate": False}
    depth, intrinsics = depth_at_resolution(gt, points.shape[1:3])
    gt_points = lift_depth(depth, intrinsics, gt.poses)
    usable = (depth > 0) & np.isfinite(gt_points).all(axis=-1) & np.isfinite(points).all(axis=-1)
    source, target = points[usable], gt_points[usable]
    stride = max(1, int(np.ceil(len(source) / opts.max_align_points)))
    sim3 = umeyama_alignment(source[::stride], target[::stride])
    return sim3.apply(points), {"scale": sim3.scale, "degenerate": sim3.degenerate}


def relative_point_errors(gt: SceneGroundTruth, points: np.ndarray) -> np.ndarray:
    """(N, h, w) || point - GT point || / GT depth at the points' resolution (NaN without GT)."""
    depth, intrinsics = depth_at_resolution(gt, points.shape[1:3])
    gt_points = lift_depth(depth, intrinsics, gt.poses)
    with np.errstate(invalid="ignore", divide="ignore"):
        errors = np.linalg.norm(points - gt_points, axis=-1) / depth
    return np.where(depth > 0, errors, np.nan)


def iggt_scene(gt: SceneGroundTruth, pred: ScenePrediction, opts: IggtOptions | None = None) -> dict:
    """IGGT statistics of one scene: per-frame depth values, 2D confusion and voxel counts."""
    opts = opts or IggtOptions()
    out: dict = {}
    if pred.depth is not None:
        depth_args = (opts.gt_percentile_cut, opts.percentile_over, opts.nonfinite)
        per_view = per_view_depth_metrics(gt.depth, pred.depth, *depth_args)
        mvd = multi_view_depth_metrics(gt.depth, pred.depth, *depth_args)
        out["depth_abs_rel"] = per_view.per_frame_abs_rel.tolist()
        out["depth_inlier_103"] = per_view.per_frame_inlier_103.tolist()
        out["depth_delta_125"] = per_view.per_frame_delta_125.tolist()
        out["mvd_abs_rel"] = mvd.per_frame_abs_rel.tolist()
        out["mvd_inlier_103"] = mvd.per_frame_inlier_103.tolist()
        out["mvd_delta_125"] = mvd.per_frame_delta_125.tolist()
    panoptic = panoptic_pixels(gt, pred)
    if panoptic is not None:
        instance = _resize_to_gt(panoptic[1], gt)
        frames = per_frame_matched_instances(gt.instance, instance)
        out["matched_miou"] = [m.miou for m in frames]
        out["matched_macc"] = [m.macc for m in frames]
        scene = matched_instances(gt.instance, instance)
        out["matched_scene"] = {"miou": scene.miou, "macc": scene.macc, "num_matches": scene.num_matches}
    semantic = pred.semantic_ids(gt.class_ids)
    if semantic is not None:
        out["confusion_2d"] = confusion_matrix(
            gt.semantic, _resize_to_gt(semantic, gt), gt.class_ids
        ).tolist()
    points = alignment = None
    if pred.points is not None:
        points, alignment = aligned_points(gt, pred, opts)
        if pred.confidence is not None:
            out["confidence"] = confidence_ranking(relative_point_errors(gt, points), pred.confidence)
    if semantic is not None and points is not None:
        gt_points = lift_depth(gt.depth, gt.intrinsics, gt.poses)
        gt_valid = (gt.depth > 0) & np.isfinite(gt_points).all(axis=-1)
        sem = (
            semantic
            if semantic.shape[1:3] == points.shape[1:3]
            else nearest_resize(semantic, points.shape[1:3], axis=1)
        )
        conf = None if pred.confidence is None else np.asarray(pred.confidence).reshape(-1)
        counts = voxel_counts(
            gt_points[gt_valid], np.asarray(gt.semantic)[gt_valid], points.reshape(-1, 3), sem.reshape(-1),
            gt.class_ids, opts.voxel_size, conf, opts.min_confidence, opts.min_points_per_voxel,
        )  # fmt: skip
        out["voxel"] = {"tp": counts.tp.tolist(), "fp": counts.fp.tolist(), "fn": counts.fn.tolist()}
        out["alignment"] = alignment
    return out


def panoptic_from_queries(
    pred: ScenePrediction, thing_ids, mask_threshold: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (semantic (N, h, w), instance (N, h, w)) from queries: each pixel takes the query with the
    highest score * mask probability if that mask probability is >= `mask_threshold`, else -1 / 0;
    thing queries give instance id k + 1, stuff queries 0."""
    masks = np.asarray(pred.mask_probs)
    scores = np.asarray(pred.query_scores, np.float64)
    classes = np.asarray(pred.query_classes, np.int64)
    best = np.full(masks.shape[1:], -np.inf)
    winner = np.zeros(masks.shape[1:], np.int64)
    prob = np.zeros(masks.shape[1:])
    for k in range(masks.shape[0]):  # one query at a time: a (K, N, h, w) product may not fit in memory
        mask = np.asarray(masks[k], np.float64)
        better = mask * scores[k] > best
        best[better] = mask[better] * scores[k]
        winner[better] = k
        prob[better] = mask[better]
    keep = prob >= mask_threshold
    semantic = np.where(keep, classes[winner], -1)
    is_thing = np.isin(classes, list(thing_ids))
    instance = np.where(keep & is_thing[winner], winner + 1, 0)
    return semantic, instance


def panoptic_pixels(gt: SceneGroundTruth, pred: ScenePrediction) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-pixel (semantic, instance) (N, h, w) of a prediction: its own maps, else from its queries."""
    if pred.instance is not None and pred.semantic_ids(gt.class_ids) is not None:
        return pred.semantic_ids(gt.class_ids), np.asarray(pred.instance)
    if pred.mask_probs is not None and pred.query_scores is not None and pred.query_classes is not None:
        return panoptic_from_queries(pred, gt.thing_ids)
    return None


def pq_scene(gt: SceneGroundTruth, pred: ScenePrediction, opts: PqOptions | None = None) -> dict:
    """Scene PQ / SQ / RQ (in [0, 1]) over all frames of the scene."""
    opts = opts or PqOptions()
    panoptic = panoptic_pixels(gt, pred)
    if panoptic is None:
        raise ValueError("PQ needs panoptic (semantic + instance) predictions or query masks")
    semantic, instance = panoptic
    result = scene_panoptic_quality(
        gt.semantic, gt.instance, _resize_to_gt(semantic, gt), _resize_to_gt(instance, gt),
        gt.thing_ids, gt.stuff_ids, gt_ignore_label=-1, robust=opts.robust,
        float32_areas=opts.float32_areas, pred_void_as_stuff=opts.pred_void_as_stuff,
    )  # fmt: skip
    return {"pq": result.pq, "sq": result.sq, "rq": result.rq, "pq_things": result.pq_things,
            "pq_stuff": result.pq_stuff}  # fmt: skip


def cameras_scene(gt: SceneGroundTruth, pred: ScenePrediction) -> dict:
    """Camera statistics of one scene (`pano3d.eval.cameras.camera_scene`): predicted c2w poses
    against the GT poses, and predicted intrinsics against GT (when the prediction has them)."""
    if pred.camera_poses is None:
        raise ValueError("the camera protocol needs predicted camera_poses (N, 4, 4)")
    with_k = pred.intrinsics is not None and pred.size is not None
    return camera_scene(
        gt.poses, pred.camera_poses,
        gt.intrinsics if with_k else None, tuple(gt.depth.shape[1:3]) if with_k else None,
        pred.intrinsics if with_k else None, pred.size if with_k else None,
    )  # fmt: skip
