import numpy as np
import pytest

from pano3d.eval.instance_ap import InstanceEvalSpec, InstanceMatchStats, summarize
from pano3d.eval.protocols import (
    IggtOptions,
    UniteOptions,
    iggt_scene,
    panoptic_from_queries,
    pq_scene,
    unite_scene,
)
from pano3d.eval.scene import SceneGroundTruth, ScenePrediction, select_frames
from pano3d.eval.semantic import semantic_metrics
from pano3d.geometry.arrays import lift_depth

CLASS_NAMES = ("wall", "floor", "chair", "table")
THING_IDS = (2, 3)
# (class, instance, x0, x1, y0, y1) boxes on the wall plane, in world metres
BOXES = ((2, 1, -1.5, -0.5, -1.0, 0.0), (2, 2, 0.3, 1.3, -1.0, 0.0), (3, 3, -0.6, 0.4, 0.2, 0.9))


def labels_at(points):
    """Analytic (semantic, instance) of world points (..., 3) on the plane scene."""
    x, y = points[..., 0], points[..., 1]
    semantic = np.where(y > 1.0, 1, 0)
    instance = np.zeros_like(semantic)
    for cls, inst, x0, x1, y0, y1 in BOXES:
        inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        semantic = np.where(inside, cls, semantic)
        instance = np.where(inside, inst, instance)
    return semantic, instance


def make_plane_scene(frames=3, height=24, width=32, name="plane"):
    """Cameras translated along x in front of a labelled wall at z = 3.03 m (OpenCV axes, c2w poses)."""
    intrinsics = np.repeat(
        np.array([[20.0, 0, (width - 1) / 2], [0, 20.0, (height - 1) / 2], [0, 0, 1]])[None], frames, 0
    )
    poses = np.repeat(np.eye(4)[None], frames, 0)
    poses[:, 0, 3] = np.linspace(-0.4, 0.4, frames)
    depth = np.full((frames, height, width), 3.03)
    points = lift_depth(depth, intrinsics, poses)
    semantic, instance = labels_at(points)
    vertices = points.reshape(-1, 3)  # every vertex coincides with a lifted pixel of some frame
    vertex_semantic, vertex_instance = labels_at(vertices)
    gt = SceneGroundTruth(
        name, depth, intrinsics, poses, semantic, instance, (0, 1, 2, 3), CLASS_NAMES, THING_IDS,
        vertices, vertex_semantic, vertex_instance, tuple(str(i) for i in range(frames)),
    )  # fmt: skip
    return gt


def perfect_prediction(gt, depth_scale=2.0):
    instances = [i for i in np.unique(gt.instance) if i > 0]
    masks = np.stack([(gt.instance == i).astype(np.float32) for i in instances])
    classes = np.array([gt.semantic[gt.instance == i][0] for i in instances])
    return ScenePrediction(
        class_probs=np.eye(len(gt.class_ids), dtype=np.float32)[gt.semantic],
        mask_probs=masks, query_scores=np.linspace(0.9, 0.5, len(instances)), query_classes=classes,
        instance=gt.instance.copy(), points=lift_depth(gt.depth, gt.intrinsics, gt.poses),
        confidence=np.ones(gt.depth.shape), depth=gt.depth * depth_scale,
    )  # fmt: skip


EXACT = UniteOptions(downsample_voxel=None, min_region_size=20)


def _unite_numbers(stats, gt):
    semantic = semantic_metrics(np.array(stats["semantic_confusion"]), gt.class_names)
    agnostic = summarize(
        InstanceMatchStats.from_json(stats["instances"]["agnostic"]), InstanceEvalSpec((1,), ("i",))
    )
    return semantic, agnostic


def test_unite_perfect_prediction():
    gt = make_plane_scene()
    stats = unite_scene(gt, perfect_prediction(gt), EXACT)
    semantic, agnostic = _unite_numbers(stats, gt)
    assert semantic.miou == 1.0 and semantic.macc == 1.0
    assert agnostic.ap == pytest.approx(1.0, abs=1e-12) and agnostic.ap25 == pytest.approx(1.0, abs=1e-12)
    aware = InstanceMatchStats.from_json(stats["instances"]["class_aware"])
    assert aware.example_true.all() and aware.hard_false_negatives.sum() == 0


def test_unite_default_downsampling_is_close_to_perfect():
    gt = make_plane_scene()
    semantic, agnostic = _unite_numbers(
        unite_scene(gt, perfect_prediction(gt), UniteOptions(min_region_size=20)), gt
    )
    assert semantic.miou > 0.8 and agnostic.ap50 > 0.9


def test_unite_missing_instance_and_wrong_classes():
    gt = make_plane_scene()
    pred = perfect_prediction(gt)
    pred.mask_probs, pred.query_scores, pred.query_classes = pred.mask_probs[:2], pred.query_scores[:2], None
    _, agnostic = _unite_numbers(unite_scene(gt, pred, EXACT), gt)
    # 2 of 3 GT found with precision 1: PR points (P 1, R 2/3), (P 1, R 1/3), (P 1, R 0) -> AP = 2/3
    assert agnostic.ap == pytest.approx(2 / 3)
    pred.class_probs = np.roll(pred.class_probs, 1, axis=-1)  # every pixel gets the next class
    semantic, _ = _unite_numbers(unite_scene(gt, pred, EXACT), gt)
    assert semantic.miou == 0.0


def test_unite_far_vertices_stay_unlabelled():
    gt = make_plane_scene()
    gt.mesh_vertices = gt.mesh_vertices + np.array([0.0, 0.0, 1.0])  # 1 m behind every lifted point
    opts = UniteOptions(downsample_voxel=None, min_region_size=20, max_distance=0.5)
    semantic, _ = _unite_numbers(unite_scene(gt, perfect_prediction(gt), opts), gt)
    assert semantic.miou == 0.0 and np.all(semantic.fn > 0)


def test_iggt_perfect_prediction_and_alignment():
    gt = make_plane_scene()
    pred = perfect_prediction(gt)
    stats = iggt_scene(gt, pred, IggtOptions(align=False))
    assert (
        stats["depth_abs_rel"] == pytest.approx([0.0] * 3, abs=1e-9)
        and stats["depth_inlier_103"] == [100.0] * 3
    )
    assert stats["mvd_inlier_103"] == [100.0] * 3
    assert semantic_metrics(np.array(stats["confusion_2d"]), CLASS_NAMES).miou == 1.0
    assert np.sum(stats["voxel"]["fp"]) == 0 and np.sum(stats["voxel"]["fn"]) == 0
    # the same points in another similarity frame: aligned back before voxelising
    rotation = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    pred.points = 0.5 * pred.points @ rotation.T + np.array([3.0, -1.0, 2.0])
    stats = iggt_scene(gt, pred)
    assert stats["alignment"]["scale"] == pytest.approx(2.0)
    tp, fp, fn = (np.sum(stats["voxel"][k]) for k in ("tp", "fp", "fn"))
    assert tp / (tp + fp + fn) > 0.95
    unaligned = iggt_scene(gt, pred, IggtOptions(align=False))["voxel"]
    assert np.sum(unaligned["tp"]) == 0


def test_pq_perfect_and_from_queries():
    gt = make_plane_scene()
    pred = perfect_prediction(gt)
    assert pq_scene(gt, pred)["pq"] == 1.0
    pred.instance = None
    stuff_masks = np.stack([(gt.semantic == c).astype(np.float32) for c in (0, 1)])
    pred.mask_probs = np.concatenate([pred.mask_probs, stuff_masks])
    pred.query_scores = np.r_[pred.query_scores, 0.3, 0.3]
    pred.query_classes = np.r_[pred.query_classes, 0, 1]
    semantic, instance = panoptic_from_queries(pred, gt.thing_ids)
    np.testing.assert_array_equal(semantic, gt.semantic)
    assert pq_scene(gt, pred)["pq"] == 1.0


def test_select_frames():
    np.testing.assert_array_equal(select_frames(5), np.arange(5))
    np.testing.assert_array_equal(select_frames(101, "linspace", 5), [0, 25, 50, 75, 100])
    ablation = select_frames(1000, "uniform200_first20")
    assert len(ablation) == 20 and ablation[0] == 0 and ablation[1] == 5  # round(999 / 199) = 5
    assert len(select_frames(10, "uniform200_first20")) == 10
    assert len(select_frames(0, "linspace")) == 0
    with pytest.raises(ValueError):
        select_frames(3, "random")


def test_depth_at_a_lower_resolution_keeps_frames_and_pixel_centres():
    from pano3d.eval.scene import depth_at_resolution

    gt = make_plane_scene(frames=3, height=24, width=32)
    gt.depth[1] = 5.0
    depth, intrinsics = depth_at_resolution(gt, (12, 16))
    assert depth.shape == (3, 12, 16) and intrinsics.shape == (3, 3, 3)
    np.testing.assert_array_equal(depth[1], 5.0)
    np.testing.assert_allclose(intrinsics[:, 0, 2], ((32 - 1) / 2 + 0.5) / 2 - 0.5)
    coarse = perfect_prediction(gt)
    coarse.points = coarse.points[:, ::2, ::2]  # points at half the GT resolution still align
    coarse.confidence = coarse.confidence[:, ::2, ::2]
    stats = iggt_scene(gt, coarse, IggtOptions())
    assert stats["alignment"]["degenerate"] is False


def test_iggt_confidence_ranks_the_points_by_their_3d_error():
    gt = make_plane_scene()
    pred = perfect_prediction(gt)
    rng = np.random.default_rng(0)
    noise = rng.exponential(0.05, gt.depth.shape)
    pred.points = pred.points + noise[..., None] * np.array([0.0, 0.0, 1.0]) * gt.depth[..., None]
    pred.confidence = 1.0 / (1.0 + noise)  # exact ranking: highest confidence = smallest error
    stats = iggt_scene(gt, pred, IggtOptions(align=False))["confidence"]
    assert stats["auroc"] == pytest.approx(1.0) and stats["ause"] == pytest.approx(0.0, abs=1e-12)
    assert stats["curve"][0] == pytest.approx(noise.mean(), rel=1e-6)
    pred.confidence = rng.random(gt.depth.shape)  # no information
    stats = iggt_scene(gt, pred, IggtOptions(align=False))["confidence"]
    assert 0.4 < stats["auroc"] < 0.6 and stats["ause"] > 0
