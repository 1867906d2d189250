"""Property-based tests (hypothesis, derandomized) for what the existing property tests miss:
image decoding of arbitrary sizes and modes, the PLY writer against trimesh, the assignment solver
on random and degenerate costs, and metric symmetry / relabelling invariance.

Already covered elsewhere (not repeated): semantic metric bounds and perfect prediction
(test_eval_semantic), PQ bounds (test_eval_panoptic_quality), instance AP bounds and perfect
prediction (test_eval_instance_ap), voxel and depth metrics, Umeyama alignment (test_geometry_alignment).
"""

from __future__ import annotations

import io
import itertools

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from pano3d.errors import NonFiniteError, UserError

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

# ------------------------------------------------------------------------------------ image loading

MODES = ["RGB", "RGBA", "L", "LA", "P", "CMYK", "I;16", "I", "F", "1", "PA"]


def _image(mode: str, width: int, height: int, seed: int) -> Image.Image:
    rng = np.random.default_rng(seed)
    if mode in ("I;16",):
        return Image.fromarray(rng.integers(0, 65535, (height, width), dtype=np.uint16))
    if mode == "I":
        return Image.fromarray(rng.integers(0, 2**20, (height, width)).astype(np.int32))
    if mode == "F":
        return Image.fromarray(rng.random((height, width)).astype(np.float32))
    rgba = Image.fromarray(rng.integers(0, 256, (height, width, 4), dtype=np.uint8), "RGBA")
    if mode == "PA":
        return rgba.convert("RGB").convert("P").convert("PA")
    return rgba.convert(mode)


@SETTINGS
@given(
    mode=st.sampled_from(MODES),
    width=st.integers(16, 80),
    height=st.integers(16, 80),
    fmt=st.sampled_from(["PNG", "TIFF", "JPEG", "BMP", "WEBP"]),
    seed=st.integers(0, 1000),
)
def test_any_image_pillow_writes_loads_as_rgb_uint8(tmp_path, mode, width, height, fmt, seed):
    from pano3d.inference.inputs import load_image

    img = _image(mode, width, height, seed)
    suffix = {"PNG": ".png", "TIFF": ".tif", "JPEG": ".jpg", "BMP": ".bmp", "WEBP": ".webp"}[fmt]
    buffer = io.BytesIO()
    try:
        img.save(buffer, format=fmt)
    except (OSError, ValueError, KeyError):
        return  # this format cannot store this mode (e.g. JPEG + RGBA): nothing to load
    path = tmp_path / f"img_{mode.replace(';', '_')}{suffix}"
    path.write_bytes(buffer.getvalue())
    array = load_image(path)
    assert array.dtype == np.uint8 and array.shape == (height, width, 3)
    assert array.flags["C_CONTIGUOUS"]


@SETTINGS
@given(data=st.binary(min_size=0, max_size=300), fmt=st.sampled_from([".png", ".jpg", ".tif", ".webp"]))
def test_random_bytes_are_a_user_error_never_a_crash(tmp_path, data, fmt):
    from pano3d.inference.inputs import load_image

    path = tmp_path / f"x{fmt}"
    path.write_bytes(data)
    with pytest.raises(UserError, match="x"):
        load_image(path)


@SETTINGS
@given(cut=st.floats(0.0, 0.95), fmt=st.sampled_from(["PNG", "JPEG"]))
def test_truncated_files_are_a_user_error_never_a_crash(tmp_path, cut, fmt):
    from pano3d.inference.inputs import load_image

    rng = np.random.default_rng(0)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)).save(buffer, format=fmt)
    data = buffer.getvalue()
    path = tmp_path / "cut.img"
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(UserError, match="cut.img"):
        load_image(path)


# ------------------------------------------------------------------------------------ PLY


@SETTINGS
@given(num_points=st.integers(0, 200), seed=st.integers(0, 10_000), scale=st.sampled_from([1e-3, 1.0, 1e4]))
def test_ply_round_trip_with_trimesh(tmp_path, num_points, seed, scale):
    import trimesh

    from pano3d.export.ply import VERTEX_DTYPE, ply_header, write_ply
    from pano3d.export.pointcloud import PointCloud

    rng = np.random.default_rng(seed)
    cloud = PointCloud(
        xyz=(rng.standard_normal((num_points, 3)) * scale).astype(np.float32),
        rgb=rng.integers(0, 256, (num_points, 3), dtype=np.uint8),
        confidence=(1 + rng.random(num_points) * 10).astype(np.float32),
        semantic=rng.integers(-1, 200, num_points).astype(np.int32),
        instance=rng.integers(0, 2**31 - 1, num_points).astype(np.int32),
        source_index=np.arange(num_points, dtype=np.int64),
    )
    path = tmp_path / "cloud.ply"
    write_ply(path, cloud)
    raw = path.read_bytes()
    header = ply_header(num_points)
    assert raw.startswith(header) and len(raw) == len(header) + num_points * VERTEX_DTYPE.itemsize
    vertices = np.frombuffer(raw[len(header) :], VERTEX_DTYPE)
    np.testing.assert_array_equal(vertices["semantic"], cloud.semantic)
    np.testing.assert_array_equal(vertices["instance"], cloud.instance)
    np.testing.assert_array_equal(vertices["confidence"], cloud.confidence)
    if num_points == 0:
        return
    loaded = trimesh.load(path, process=False)
    np.testing.assert_array_equal(np.asarray(loaded.vertices, np.float32), cloud.xyz)
    colors = np.asarray(loaded.colors)[:, :3] if hasattr(loaded, "colors") else None
    if colors is not None and len(colors):
        np.testing.assert_array_equal(colors.astype(np.uint8), cloud.rgb)


# ------------------------------------------------------------------------------------ matcher


def _brute_force(cost: np.ndarray) -> float:
    k, m = cost.shape
    if k >= m:
        return min(
            sum(cost[r, c] for c, r in enumerate(rows)) for rows in itertools.permutations(range(k), m)
        )
    return min(sum(cost[r, c] for r, c in enumerate(cols)) for cols in itertools.permutations(range(m), k))


@SETTINGS
@given(
    k=st.integers(1, 5),
    m=st.integers(1, 5),
    seed=st.integers(0, 10_000),
    kind=st.sampled_from(["random", "ties", "constant", "huge", "tiny", "negative"]),
)
def test_solve_assignment_is_optimal_on_random_and_degenerate_costs(k, m, seed, kind):
    from pano3d.losses.matcher import solve_assignment

    rng = np.random.default_rng(seed)
    cost = {
        "random": lambda: rng.random((k, m)),
        "ties": lambda: rng.integers(0, 2, (k, m)).astype(np.float64),
        "constant": lambda: np.full((k, m), 0.5),
        "huge": lambda: rng.random((k, m)) * 1e30,
        "tiny": lambda: rng.random((k, m)) * 1e-30,
        "negative": lambda: -rng.random((k, m)) * 5,
    }[kind]()
    rows, cols = solve_assignment(torch.from_numpy(cost))
    rows, cols = rows.numpy(), cols.numpy()
    assert len(rows) == len(cols) == min(k, m)
    assert len(set(rows)) == len(rows) and len(set(cols)) == len(cols)
    assert list(rows) == sorted(rows)
    total = float(cost[rows, cols].sum())
    best = _brute_force(cost)
    assert total <= best + 1e-9 * max(1.0, abs(best))


@SETTINGS
@given(
    k=st.integers(1, 5),
    m=st.integers(1, 5),
    seed=st.integers(0, 10_000),
    bad=st.sampled_from([float("nan"), float("inf"), -float("inf")]),
)
def test_solve_assignment_rejects_any_non_finite_entry(k, m, seed, bad):
    from pano3d.losses.matcher import solve_assignment

    rng = np.random.default_rng(seed)
    cost = rng.random((k, m))
    cost[rng.integers(k), rng.integers(m)] = bad
    with pytest.raises(NonFiniteError):
        solve_assignment(torch.from_numpy(cost))


@SETTINGS
@given(seed=st.integers(0, 10_000), nan_in=st.sampled_from(["class", "mask"]))
def test_hungarian_matcher_rejects_non_finite_logits(seed, nan_in):
    from pano3d.losses.matcher import HungarianMatcher
    from pano3d.losses.targets import Targets

    g = torch.Generator().manual_seed(seed)
    k, c, n, h, w = 3, 4, 2, 8, 8
    class_logits = torch.randn(1, k, c + 1, generator=g)
    mask_logits = torch.randn(1, k, n, h, w, generator=g)
    target = Targets(
        labels=torch.tensor([0, 2]),
        masks=torch.rand(2, n, h, w, generator=g) > 0.5,
        valid=torch.ones(n, h, w, dtype=torch.bool),
    )
    matcher = HungarianMatcher(num_points=64)
    indices = matcher(class_logits, mask_logits, [target], generator=g)
    assert len(indices[0][0]) == 2
    (class_logits if nan_in == "class" else mask_logits).view(-1)[seed % 5] = float("nan")
    with pytest.raises(NonFiniteError, match="layer final"):
        matcher(class_logits, mask_logits, [target], generator=g)


# ------------------------------------------------------------------------------------ metrics


@SETTINGS
@given(num_classes=st.integers(1, 6), size=st.integers(1, 300), seed=st.integers(0, 10_000))
def test_semantic_iou_is_symmetric_and_invariant_to_point_order(num_classes, size, seed):
    from pano3d.eval.semantic import evaluate_labels

    rng = np.random.default_rng(seed)
    ids = list(range(10, 10 + num_classes))
    names = [f"c{i}" for i in ids]
    gt, pred = rng.choice(ids, size), rng.choice(ids, size)
    a, b = evaluate_labels(gt, pred, ids, names), evaluate_labels(pred, gt, ids, names)
    np.testing.assert_array_equal(a.iou, b.iou)  # IoU = tp / (tp + fp + fn) is symmetric
    np.testing.assert_array_equal(a.tp, b.tp)
    np.testing.assert_array_equal(a.fp, b.fn)
    order = rng.permutation(size)
    c = evaluate_labels(gt[order], pred[order], ids, names)
    np.testing.assert_array_equal(a.iou, c.iou)
    assert np.isnan(a.miou) or 0.0 <= a.miou <= 1.0


@SETTINGS
@given(seed=st.integers(0, 10_000), size=st.integers(50, 400))
def test_panoptic_quality_symmetric_invariant_to_instance_ids_and_perfect(seed, size):
    from pano3d.eval.panoptic_quality import scene_panoptic_quality

    rng = np.random.default_rng(seed)
    things, stuff = [1, 2], [3]
    sem_a = rng.choice([1, 2, 3], size)
    ins_a = np.where(sem_a == 3, 0, rng.integers(1, 5, size))
    sem_b = np.where(rng.random(size) < 0.2, rng.choice([1, 2, 3], size), sem_a)
    ins_b = np.where(sem_b == 3, 0, np.where(rng.random(size) < 0.2, rng.integers(1, 5, size), ins_a))
    ab = scene_panoptic_quality(sem_a, ins_a, sem_b, ins_b, things, stuff, robust=0.0)
    ba = scene_panoptic_quality(sem_b, ins_b, sem_a, ins_a, things, stuff, robust=0.0)
    assert ab.pq == pytest.approx(ba.pq, nan_ok=True)  # matching at IoU > 0.5 is symmetric
    assert ab.sq == pytest.approx(ba.sq, nan_ok=True)
    relabel = rng.permutation(100)[1:10] + 1  # instance ids are arbitrary names
    relabelled = np.where(ins_b > 0, relabel[ins_b], 0)
    moved = scene_panoptic_quality(sem_a, ins_a, sem_b, relabelled, things, stuff, robust=0.0)
    assert moved.pq == pytest.approx(ab.pq, nan_ok=True)
    perfect = scene_panoptic_quality(sem_a, ins_a, sem_a, ins_a, things, stuff, robust=0.0)
    assert perfect.pq == pytest.approx(1.0)
    for value in (ab.pq, ab.sq, ab.rq):
        assert np.isnan(value) or 0.0 <= value <= 1.0
