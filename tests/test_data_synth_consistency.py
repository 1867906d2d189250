"""Multi-view consistency of generated scenes, checked with plain pinhole geometry (no renderer code):
unproject view i with its depth, intrinsics and pose, project into view j and compare."""

from __future__ import annotations

import numpy as np
import pytest

from pano3d.data.reader import SceneFolder
from pano3d.data.synth.classes import CLASS_NAMES
from pano3d.data.synth.generate import generate_scene
from pano3d.data.synth.writer import write_scene

WIDTH, HEIGHT, FRAMES = 64, 48, 8


@pytest.fixture(scope="module")
def scene_on_disk(tmp_path_factory):
    scene = generate_scene(seed=11, frames=FRAMES, size=(WIDTH, HEIGHT))
    folder = write_scene(scene, tmp_path_factory.mktemp("synth") / "scene_0000", mesh_max_edge=0.1)
    return scene, SceneFolder(folder)


def unproject(depth: np.ndarray, k: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """depth (H, W) -> world points (H, W, 3), pixel centres at integer coordinates."""
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]].astype(np.float64)
    x = (u - k[0, 2]) / k[0, 0] * depth
    y = (v - k[1, 2]) / k[1, 1] * depth
    camera = np.stack([x, y, depth], axis=-1)
    return camera @ c2w[:3, :3].T + c2w[:3, 3]


def project(points: np.ndarray, k: np.ndarray, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """world points (M, 3) -> pixel coordinates (M, 2), z-depth (M,)."""
    camera = (points - c2w[:3, 3]) @ c2w[:3, :3]
    z = camera[:, 2]
    safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = np.stack([camera[:, 0] / safe * k[0, 0] + k[0, 2], camera[:, 1] / safe * k[1, 1] + k[1, 2]], axis=1)
    return uv, z


def in_image(pixel: np.ndarray) -> np.ndarray:
    return (pixel[:, 0] >= 0) & (pixel[:, 0] < WIDTH) & (pixel[:, 1] >= 0) & (pixel[:, 1] < HEIGHT)


def boundary_mask(depth: np.ndarray, semantic: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """Pixels near a label boundary, a >5 % depth jump or a crease (where the surface is not planar).

    On a plane, 1 / depth is an affine function of the pixel coordinates, so its second differences
    vanish; a crease (wall corner, box edge) shows up as a non-zero second difference.
    """
    h, w = depth.shape
    inverse = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-9), 0.0)
    crease = np.zeros((h, w), dtype=bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        padded = np.pad(inverse, 1, mode="edge")
        before = padded[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        after = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        crease |= np.abs(before + after - 2 * inverse) > 0.005 * np.maximum(inverse, 1e-9)
    pad = [np.pad(a, 1, mode="edge") for a in (depth, semantic, instance, crease)]
    edge = np.zeros((h, w), dtype=bool)
    for dy in range(3):
        for dx in range(3):
            d, s, i, c = (p[dy : dy + h, dx : dx + w] for p in pad)
            edge |= (
                (s != semantic) | (i != instance) | (np.abs(d - depth) > 0.05 * np.maximum(depth, 1e-6)) | c
            )
    return edge


def inverse_depth_at(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of 1 / depth at sub-pixel points (M, 2); exact on planar surfaces,
    since 1 / z is an affine function of the pixel coordinates there."""
    inverse = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-9), 0.0)
    u0 = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, depth.shape[1] - 2)
    v0 = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, depth.shape[0] - 2)
    fu, fv = np.clip(uv[:, 0] - u0, 0, 1), np.clip(uv[:, 1] - v0, 0, 1)
    top = inverse[v0, u0] * (1 - fu) + inverse[v0, u0 + 1] * fu
    bottom = inverse[v0 + 1, u0] * (1 - fu) + inverse[v0 + 1, u0 + 1] * fu
    return top * (1 - fv) + bottom * fv


def reprojection_stats(sample, i: int, j: int):
    """(visible points, fraction with depth within 1 %, instance agreement, semantic agreement)."""
    depth = sample["depth"].numpy().astype(np.float64)
    k = sample["intrinsics"].numpy().astype(np.float64)
    pose = sample["camera_poses"].numpy().astype(np.float64)
    instance = sample["instance"].numpy()
    semantic = sample["semantic"].numpy()
    valid_i = depth[i] > 0
    points = unproject(depth[i], k[i], pose[i])[valid_i]
    uv, z = project(points, k[j], pose[j])
    pixel = np.round(uv).astype(np.int64)
    inside = (z > 0.05) & in_image(pixel)
    pixel, z, uv = pixel[inside], z[inside], uv[inside]
    source_instance = instance[i][valid_i][inside]
    source_semantic = semantic[i][valid_i][inside]
    target_depth = 1.0 / np.maximum(inverse_depth_at(depth[j], uv), 1e-9)
    edge = boundary_mask(depth[j], semantic[j], instance[j])[pixel[:, 1], pixel[:, 0]]
    visible = (depth[j][pixel[:, 1], pixel[:, 0]] > 0) & (z <= target_depth * 1.03) & ~edge
    if not visible.any():
        return 0, float("nan"), float("nan"), float("nan")
    depth_ok = np.abs(z - target_depth)[visible] <= 0.01 * target_depth[visible]
    instance_ok = source_instance[visible] == instance[j][pixel[visible, 1], pixel[visible, 0]]
    semantic_ok = source_semantic[visible] == semantic[j][pixel[visible, 1], pixel[visible, 0]]
    return int(visible.sum()), depth_ok.mean(), instance_ok.mean(), semantic_ok.mean()


def test_views_agree_on_depth_and_instances(scene_on_disk):
    _, folder = scene_on_disk
    sample = folder.read()
    checked_pairs = 0
    for i in range(FRAMES):
        for j in (i + 1, i + 3):
            if j >= FRAMES:
                continue
            visible, depth_ok, instance_ok, semantic_ok = reprojection_stats(sample, i, j)
            if visible < 200:
                continue
            checked_pairs += 1
            assert depth_ok >= 0.99, (i, j, depth_ok)
            assert instance_ok >= 0.99, (i, j, instance_ok)
            assert semantic_ok >= 0.99, (i, j, semantic_ok)
    assert checked_pairs >= FRAMES // 2


def test_a_wrong_pose_breaks_consistency(scene_on_disk):
    """The check above can fail: shifting one camera by 5 cm makes the views disagree."""
    _, folder = scene_on_disk
    sample = folder.read()
    _, depth_ok, _, _ = reprojection_stats(sample, 2, 3)
    assert depth_ok >= 0.99
    sample["camera_poses"][3, :3, 3] += 0.05  # move one camera by 5 cm
    _, depth_ok, _, _ = reprojection_stats(sample, 2, 3)
    assert depth_ok < 0.9


def test_depth_is_z_depth_floor_and_ceiling_are_planes(scene_on_disk):
    """Unprojected floor pixels lie at z = 0 and ceiling pixels at the room height (world z up).
    If depth were the ray length instead of z-depth, off-centre pixels would miss these planes."""
    scene, folder = scene_on_disk
    sample = folder.read()
    floor, ceiling = CLASS_NAMES.index("floor"), CLASS_NAMES.index("ceiling")
    heights = {floor: [], ceiling: []}
    for f in range(FRAMES):
        points = unproject(sample["depth"][f].double().numpy(), sample["intrinsics"][f].double().numpy(),
                           sample["camera_poses"][f].double().numpy())  # fmt: skip
        semantic = sample["semantic"][f].numpy()
        for cls in heights:
            heights[cls].append(points[semantic == cls][:, 2])
    floor_z, ceiling_z = np.concatenate(heights[floor]), np.concatenate(heights[ceiling])
    assert len(floor_z) > 100
    assert np.abs(floor_z).max() < 0.01
    if len(ceiling_z):
        assert np.abs(ceiling_z - scene.geometry.room.height).max() < 0.01


def test_mesh_vertex_labels_match_rendered_labels(scene_on_disk):
    _, folder = scene_on_disk
    sample = folder.read()
    mesh = folder.read_mesh()
    agree_semantic, agree_instance, checked = 0, 0, 0
    for f in range(FRAMES):
        depth = sample["depth"][f].double().numpy()
        semantic = sample["semantic"][f].numpy()
        instance = sample["instance"][f].numpy()
        uv, z = project(mesh.vertices.astype(np.float64), sample["intrinsics"][f].double().numpy(),
                        sample["camera_poses"][f].double().numpy())  # fmt: skip
        pixel = np.round(uv).astype(np.int64)
        inside = (
            (z > 0.05)
            & (pixel[:, 0] >= 0)
            & (pixel[:, 0] < WIDTH)
            & (pixel[:, 1] >= 0)
            & (pixel[:, 1] < HEIGHT)
        )
        idx = np.flatnonzero(inside)
        px, py = pixel[idx, 0], pixel[idx, 1]
        edge = boundary_mask(depth, semantic, instance)[py, px]
        surface = 1.0 / np.maximum(inverse_depth_at(depth, uv[idx]), 1e-9)
        # visible: on the surface seen at that pixel, within 6 mm (hidden faces touching it, like a
        # shelf back against a wall or the floor under a 1 cm rug, are farther than that)
        visible = (np.abs(z[idx] - surface) <= np.minimum(0.005 * surface, 0.006)) & ~edge
        idx, px, py = idx[visible], px[visible], py[visible]
        agree_semantic += int((mesh.semantic[idx] == semantic[py, px]).sum())
        agree_instance += int((mesh.instance[idx] == instance[py, px]).sum())
        checked += len(idx)
    assert checked > 1000
    assert agree_semantic / checked >= 0.99
    assert agree_instance / checked >= 0.99


def test_mesh_covers_every_instance_with_many_vertices(scene_on_disk):
    scene, folder = scene_on_disk
    mesh = folder.read_mesh()
    ids, counts = np.unique(mesh.instance[mesh.instance > 0], return_counts=True)
    assert set(ids.tolist()) == set(scene.instance_classes)
    assert counts.min() >= 100  # ScanNet's instance AP ignores instances under 100 vertices
    for instance_id, class_index in scene.instance_classes.items():
        assert set(np.unique(mesh.semantic[mesh.instance == instance_id]).tolist()) == {class_index}
