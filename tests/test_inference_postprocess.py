from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pano3d.inference.postprocess import (
    ModelOutputs,
    PostprocessConfig,
    build_prediction,
    iter_mask_probability_tiles,
    resize_logits_rows,
    segment_geometry,
    segment_queries,
    semantic_probabilities,
)
from pano3d.prediction import Segment

CLASSES = ["wall", "chair", "table"]
IS_THING = np.array([False, True, True])
BIG = 12.0


def _class_logits(rows):
    """rows: list of (class index or 'none', strength) -> (K, C + 1) logits."""
    logits = torch.full((len(rows), len(CLASSES) + 1), -BIG)
    for k, (cls, strength) in enumerate(rows):
        logits[k, len(CLASSES) if cls == "none" else cls] = strength
    return logits


def _scene():
    """Two 6x8 frames, masks at full resolution; returns class logits, mask logits, expectations."""
    n, h, w = 2, 6, 8
    masks = torch.full((6, n, h, w), -BIG)
    masks[0, :, :3, :4] = BIG  # chair A: top-left of both frames
    masks[1, 1, :3, 4:] = BIG  # chair B: top-right of frame 1 only
    masks[2, 0, 3:] = BIG  # wall part 1: bottom of frame 0
    masks[3, 1, 3:] = BIG  # wall part 2: bottom of frame 1 (merged with part 1)
    masks[4, :, :3, :4] = BIG  # confident "no object": never kept
    masks[5, 0, :3, :2] = BIG  # table inside chair A with a weaker class score: loses the overlap
    logits = _class_logits([(1, 8.0), (1, 8.0), (0, 8.0), (0, 7.0), ("none", 8.0), (2, 3.0)])
    return logits, masks


def test_semantic_and_instances_on_hand_made_logits():
    logits, masks = _scene()
    result = segment_queries(logits, masks, (6, 8), CLASSES, IS_THING)
    sem, inst = result.semantic, result.instance
    assert (sem[:, 3:] == 0).all()
    assert (sem[:, :3, 2:4] == 1).all() and (sem[1, :3, 4:] == 1).all()
    # the table query (class prob ~0.95) adds to chair A's (~1.0) left columns: chair still wins there
    assert (sem[0, :3, :2] == 1).all()
    by_class = {}
    for seg in result.segments:
        by_class.setdefault(seg.class_name, []).append(seg)
    assert sorted(by_class) == ["chair", "wall"]
    assert len(by_class["chair"]) == 2 and len(by_class["wall"]) == 1
    wall = by_class["wall"][0]
    assert wall.query_indices == [2, 3] and not wall.is_thing
    assert (inst[:, 3:] == wall.id).all()
    chair_a = next(s for s in by_class["chair"] if s.query_indices == [0])
    chair_b = next(s for s in by_class["chair"] if s.query_indices == [1])
    # one id per query, shared by the two frames
    assert (inst[0, :3, :4] == chair_a.id).all() and (inst[1, :3, :4] == chair_a.id).all()
    assert (inst[1, :3, 4:] == chair_b.id).all() and (inst[0, :3, 4:] == 0).all()
    assert chair_a.pixel_count == 24 and chair_b.pixel_count == 12 and wall.pixel_count == 48
    assert sorted(s.id for s in result.segments) == [1, 2, 3]
    assert result.query_scores[4] < 1e-6  # "no object" query: tiny class probability
    assert 0.9 < result.query_scores[5] < result.query_scores[0]  # scored, but lost the overlap
    assert result.query_scores[0] > 0.99


def test_overlap_filter_and_object_threshold():
    logits, masks = _scene()
    strict = segment_queries(
        logits, masks, (6, 8), CLASSES, IS_THING, PostprocessConfig(object_threshold=0.99)
    )
    assert {s.class_name for s in strict.segments} == {"chair", "wall"}
    # a query sharing chair A's full mask with a lower score wins nothing and is dropped
    masks[5, :, :3, :4] = BIG
    logits[5] = _class_logits([(1, 6.0)])[0]
    result = segment_queries(logits, masks, (6, 8), CLASSES, IS_THING)
    assert all(5 not in s.query_indices for s in result.segments)
    # with a permissive overlap threshold, the table query that lost everything is still dropped (won 0)
    result = segment_queries(
        logits, masks, (6, 8), CLASSES, IS_THING, PostprocessConfig(overlap_threshold=0.0)
    )
    assert all(5 not in s.query_indices for s in result.segments)


def test_partial_overlap_kept_with_two_iterations():
    n, h, w = 1, 4, 8
    masks = torch.full((2, n, h, w), -BIG)
    masks[0, 0, :, :5] = BIG  # strong query, columns 0-4
    masks[1, 0, :, 3:] = BIG  # weaker, columns 3-7: loses columns 3-4 (2 of 5 = 40 %)
    logits = _class_logits([(1, 9.0), (2, 4.0)])
    one = segment_queries(logits, masks, (h, w), CLASSES, IS_THING, PostprocessConfig(overlap_threshold=0.5))
    assert len(one.segments) == 2
    dropped = segment_queries(
        logits, masks, (h, w), CLASSES, IS_THING, PostprocessConfig(overlap_threshold=0.7)
    )
    assert len(dropped.segments) == 1 and (dropped.instance[0, :, 5:] == 0).all()


def test_resize_matches_torch_interpolate_in_bands():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(5, 7, 9, generator=gen)
    reference = F.interpolate(logits[None], size=(23, 31), mode="bilinear", align_corners=False)[0]
    full = resize_logits_rows(logits, (23, 31), slice(0, 23))
    assert torch.allclose(full, reference, atol=1e-5)
    band = resize_logits_rows(logits, (23, 31), slice(10, 17))
    assert torch.allclose(band, reference[:, 10:17], atol=1e-5)


def test_tiles_cover_every_pixel_once():
    logits = torch.randn(4, 3, 5, 6, generator=torch.Generator().manual_seed(1))
    seen = np.zeros((3, 20, 24), int)
    for frame, rows, probs in iter_mask_probability_tiles(logits, (20, 24), tile_elements=4 * 24 * 3):
        assert probs.shape == (4, rows.stop - rows.start, 24)
        seen[frame, rows] += 1
    assert (seen == 1).all()


def test_upsampled_masks_label_interior_pixels_and_match_semantic_probabilities():
    masks = torch.full((2, 1, 4, 4), -BIG)
    masks[0, 0, :, :2] = BIG
    masks[1, 0, :, 2:] = BIG
    logits = _class_logits([(1, 8.0), (0, 8.0)])
    config = PostprocessConfig(tile_elements=2 * 16 * 3)  # force several bands
    result = segment_queries(logits, masks, (16, 16), CLASSES, IS_THING, config)
    assert (result.semantic[0, :, :6] == 1).all() and (result.semantic[0, :, 10:] == 0).all()
    probs = semantic_probabilities(logits, masks, 0, (16, 16))
    assert probs.shape == (3, 16, 16)
    np.testing.assert_array_equal(probs.argmax(0).numpy(), result.semantic[0])
    np.testing.assert_allclose(probs.max(0).values.numpy(), result.semantic_probability[0], rtol=1e-5)


def test_no_kept_queries_gives_empty_instances():
    masks = torch.full((2, 1, 4, 4), BIG)
    logits = _class_logits([("none", 8.0), ("none", 8.0)])
    result = segment_queries(logits, masks, (4, 4), CLASSES, IS_THING)
    assert result.segments == [] and (result.instance == 0).all()
    cfg = PostprocessConfig(semantic_min_probability=0.5)
    assert (segment_queries(logits, masks, (4, 4), CLASSES, IS_THING, cfg).semantic == -1).all()


def test_segment_geometry_counts_and_boxes():
    segments = [Segment(1, 1, "chair", True, 0.9, [0]), Segment(2, 0, "wall", False, 0.8, [2])]
    ids = np.array([1, 0, 1, 1, 0])
    xyz = np.array([[0, 0, 0], [9, 9, 9], [1, 2, 3], [-1, 5, 0], [4, 4, 4]], float)
    out = segment_geometry(segments, ids, xyz)
    assert out[0].point_count == 3
    np.testing.assert_allclose(out[0].box_min, [-0.98, 0.04, 0.0])  # 1st / 99th percentiles
    np.testing.assert_allclose(out[0].box_max, [0.98, 4.94, 2.94])
    assert out[1].point_count == 0 and out[1].box_min is None


def test_build_prediction_fills_every_field():
    logits, masks = _scene()
    n, h, w = 2, 6, 8
    gen = np.random.default_rng(0)
    conf = np.full((n, h, w), 3.0, np.float32)
    conf[0, 0, 0] = 1.0  # filtered out of the segment geometry
    outputs = ModelOutputs(
        points=torch.from_numpy(gen.normal(size=(n, h, w, 3)).astype(np.float32)),
        conf=torch.from_numpy(conf),
        camera_poses=torch.eye(4).repeat(n, 1, 1),
        intrinsics=torch.eye(3).repeat(n, 1, 1),
        class_logits=logits,
        mask_logits=masks.half(),
        query_embeddings=torch.randn(6, 5),
        logit_scale=10.0,
    )
    images = gen.integers(0, 255, size=(n, h, w, 3), dtype=np.uint8)
    pred = build_prediction(outputs, images, ["a", "b"], CLASSES, IS_THING, notes=["no resize"])
    assert pred.query_mask_logits.dtype == np.float16 and pred.query_mask_logits.shape == (6, n, h, w)
    chair_a = next(s for s in pred.segments if s.query_indices == [0])
    assert chair_a.point_count == chair_a.pixel_count - 1
    assert pred.notes == ["no resize"] and pred.has_queries
    with pytest.raises(ValueError):
        build_prediction(outputs, images, ["a"], CLASSES, IS_THING)
    dense = build_prediction(
        replace(outputs, query_embeddings=None, logit_scale=None), images, ["a", "b"], CLASSES, IS_THING
    )
    assert not dense.has_queries and dense.query_mask_logits.shape == (6, n, h, w)
    assert "query_embeddings" not in dense.to_npz_arrays() and "query_class_logits" in dense.to_npz_arrays()


def test_device_option_gives_the_same_labels():
    logits, masks = _scene()
    reference = segment_queries(logits, masks, (6, 8), CLASSES, IS_THING)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        result = segment_queries(
            logits, masks.half(), (6, 8), CLASSES, IS_THING, PostprocessConfig(device=device)
        )
        np.testing.assert_array_equal(result.semantic, reference.semantic)
        np.testing.assert_array_equal(result.instance, reference.instance)
        assert [s.query_indices for s in result.segments] == [s.query_indices for s in reference.segments]


def test_far_points_are_dropped_with_a_note_and_do_not_stretch_boxes():
    """Issue 15: ~30 stray points per frame kilometres away made every segment box span kilometres."""
    logits, masks = _scene()
    n, h, w = 2, 24, 32
    gen = np.random.default_rng(0)
    points = gen.uniform(-2.0, 2.0, size=(n, h, w, 3)).astype(np.float32)
    points[:, 2::16, 10::16] *= 4000.0  # the fixed-grid strays
    points[1, 0, 0] = np.nan
    outputs = ModelOutputs(
        points=torch.from_numpy(points),
        conf=torch.full((n, h, w), 3.0),
        camera_poses=torch.eye(4).repeat(n, 1, 1),
        intrinsics=torch.eye(3).repeat(n, 1, 1),
        class_logits=logits,
        mask_logits=masks.half(),
    )
    images = gen.integers(0, 255, size=(n, h, w, 3), dtype=np.uint8)
    pred = build_prediction(outputs, images, ["a", "b"], CLASSES, IS_THING)
    assert (pred.confidence == 0).sum() == 2 * 2 * 2 + 1
    assert any("4 point(s)" in note or "8 point(s)" in note for note in pred.notes), pred.notes
    assert any("1 pixel(s) had a non-finite" in note for note in pred.notes)
    for segment in pred.segments:
        if segment.box_min is not None:
            assert np.all(np.abs(segment.box_min) <= 2.0) and np.all(np.abs(segment.box_max) <= 2.0)
