"""Handheld-scan-like camera paths: smooth curves at human height through the free space of a room,
looking at furniture, with per-scene field of view and an optional smooth zoom.

`max_turn_deg` (generator version pano3d-synth-2 on): consecutive frames turn by at most this angle
(the angle of R_{i-1}^T R_i). The look-at orientations are followed along the rotation geodesic and
a turn beyond the bound is cut to it (`limit_turns`), so the camera never jumps when the look-at
target passes close to it; positions, focal lengths and every random draw are those of version 1.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage
from scipy.interpolate import CubicSpline
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation

from pano3d.data.synth.scene import SceneGeometry

WALL_MARGIN = 0.45  # metres between the camera centre and any wall
OBJECT_MARGIN = 0.3  # metres between the camera centre and any object footprint


def distance_to_quads(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Distance from 2D points to filled convex quads (0 inside). points (M, 2), quads (O, 4, 2) -> (M, O)."""
    if len(quads) == 0:
        return np.full((len(points), 0), np.inf)
    a = quads[None, :, :, :]  # (1, O, 4, 2)
    b = np.roll(quads, -1, axis=1)[None]
    p = points[:, None, None, :]  # (M, 1, 1, 2)
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
    edge_distance = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=2)  # (M, O)
    cross = ab[..., 0] * (p[..., 1] - a[..., 1]) - ab[..., 1] * (p[..., 0] - a[..., 0])  # (M, O, 4)
    inside = (cross >= 0).all(axis=2) | (cross <= 0).all(axis=2)
    return np.where(inside, 0.0, edge_distance)


def free_space(
    scene: SceneGeometry, points_xy: np.ndarray, wall_margin: float, object_margin: float
) -> np.ndarray:
    """(M, 2) -> (M,) bool: a camera could stand here (inside, away from walls and furniture)."""
    ok = scene.room.contains(points_xy) & (scene.room.wall_distance(points_xy) >= wall_margin)
    quads = np.array([o.footprint for o in scene.objects]).reshape(-1, 4, 2)
    if len(quads):
        ok &= (distance_to_quads(points_xy, quads) >= object_margin).all(axis=1)
    return ok


GRID_STEP = 0.1  # metres per cell of the free-space grid used for path planning


def _free_grid(scene: SceneGeometry, wall_margin: float, object_margin: float):
    """Cell centres (Gx, Gy, 2) and the largest connected free region (Gx, Gy) bool."""
    x_max, y_max = scene.room.polygon.max(axis=0)
    xs = np.arange(GRID_STEP / 2, x_max, GRID_STEP)
    ys = np.arange(GRID_STEP / 2, y_max, GRID_STEP)
    centers = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    free = free_space(scene, centers.reshape(-1, 2), wall_margin, object_margin).reshape(centers.shape[:2])
    labels, count = ndimage.label(free)
    if count == 0:
        return centers, free
    sizes = ndimage.sum(free, labels, index=np.arange(1, count + 1))
    return centers, labels == (1 + int(np.argmax(sizes)))


def _grid_graph(free: np.ndarray) -> csr_matrix:
    """8-connected graph over free cells, edge weights in cells."""
    index = -np.ones(free.shape, dtype=np.int64)
    index[free] = np.arange(int(free.sum()))
    rows, cols, weights = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = index[max(0, -dx) : free.shape[0] - max(0, dx), max(0, -dy) : free.shape[1] - max(0, dy)]
        b = index[max(0, dx) :, max(0, dy) : free.shape[1] + min(0, dy)][: a.shape[0], : a.shape[1]]
        both = (a >= 0) & (b >= 0)
        rows.append(a[both])
        cols.append(b[both])
        weights.append(np.full(int(both.sum()), np.hypot(dx, dy)))
    n = int(free.sum())
    rows, cols, weights = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    return csr_matrix(
        (np.concatenate([weights, weights]), (np.concatenate([rows, cols]), np.concatenate([cols, rows]))),
        shape=(n, n),
    )


def _plan_path(rng, scene: SceneGeometry, wall_margin: float, object_margin: float) -> np.ndarray | None:
    """A walk through free space: shortest paths start -> waypoint -> end, as (P, 2) points, or None."""
    centers, free = _free_grid(scene, wall_margin, object_margin)
    cells = centers[free]
    if len(cells) < 10:
        return None
    graph = _grid_graph(free)
    stops = [int(rng.integers(len(cells)))]
    path = [stops[0]]
    for _ in range(2):
        dist, pred = dijkstra(graph, indices=stops[-1], return_predecessors=True)
        dist = dist * GRID_STEP
        reachable = np.flatnonzero(np.isfinite(dist) & (dist > 1.0) & (dist < 3.5))
        if len(reachable) == 0:
            break
        goal = int(reachable[int(rng.integers(len(reachable)))])
        leg = [goal]
        while leg[-1] != stops[-1]:
            leg.append(int(pred[leg[-1]]))
        path.extend(leg[::-1][1:])
        stops.append(goal)
    return cells[path] if len(path) > 5 else None


def _resample(points: np.ndarray, samples: int) -> np.ndarray:
    """Points (P, D) resampled at `samples` equal arc-length steps (arc length of the first two dims)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1))])
    return np.stack(
        [np.interp(np.linspace(0, arc[-1], samples), arc, points[:, d]) for d in range(points.shape[1])],
        axis=1,
    )


def _smooth_positions(rng, scene: SceneGeometry, frames: int) -> np.ndarray:
    """(F, 3) camera centres along a smooth collision-free path at human height."""
    for wall_margin, object_margin in (
        [(WALL_MARGIN, OBJECT_MARGIN)] * 3 + [(0.3, 0.15)] * 3 + [(0.2, 0.05)] * 3
    ):
        route = _plan_path(rng, scene, wall_margin, object_margin)
        if route is None:
            continue
        dense = _resample(route, 200)
        for sigma in (12.0, 6.0, 2.0):
            smooth = ndimage.gaussian_filter1d(dense, sigma, axis=0, mode="nearest")
            if free_space(scene, smooth, wall_margin * 0.8, object_margin * 0.8).all():
                heights = np.interp(np.linspace(0, 1, 200), np.linspace(0, 1, 4), rng.uniform(1.3, 1.75, 4))
                return _resample(np.concatenate([smooth, heights[:, None]], axis=1), frames)
    # no free route at all (tiny, crowded room): stand in the most open spot and turn around
    centers, free = _free_grid(scene, 0.2, 0.0)
    if free.any():
        clearance = ndimage.distance_transform_edt(free)
        spot = centers[np.unravel_index(int(np.argmax(clearance)), free.shape)]
    else:
        spot = scene.room.polygon.mean(axis=0)
    return np.concatenate([np.repeat(spot[None], frames, axis=0), np.full((frames, 1), 1.5)], axis=1)


def look_at_c2w(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """OpenCV camera-to-world (x right, y down, z forward) for a z-up world. -> (4, 4)."""
    forward = target - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, position
    return c2w


def limit_turns(c2w: np.ndarray, max_turn_deg: float) -> np.ndarray:
    """Poses (F, 4, 4) whose consecutive rotations differ by at most `max_turn_deg`: frame i turns
    from frame i-1's (limited) orientation towards its own along the geodesic, by at most the bound."""
    out = np.array(c2w, np.float64, copy=True)
    limit = np.radians(max_turn_deg)
    for i in range(1, len(out)):
        previous = out[i - 1, :3, :3]
        step = Rotation.from_matrix(previous.T @ out[i, :3, :3]).as_rotvec()
        angle = float(np.linalg.norm(step))
        if angle > limit:
            out[i, :3, :3] = previous @ Rotation.from_rotvec(step * (limit / angle)).as_matrix()
    return out


def _visible_objects(
    scene: SceneGeometry, anchor: np.ndarray, candidates: np.ndarray, first_hit
) -> np.ndarray:
    """Subset of object indices whose centre is seen from `anchor` (the first surface hit is the object)."""
    if first_hit is None or len(candidates) == 0:
        return candidates
    centers = np.array([scene.objects[i].center for i in candidates])
    face, _ = first_hit(np.repeat(anchor[None], len(candidates), axis=0), centers - anchor)
    hit_instance = np.where(face >= 0, scene.face_instance[np.maximum(face, 0)], -1)
    ids = np.array([scene.objects[i].instance_id for i in candidates])
    return candidates[hit_instance == ids]


def camera_path(
    rng: np.random.Generator,
    scene: SceneGeometry,
    frames: int,
    width: int,
    height: int,
    first_hit: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    max_turn_deg: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world poses (F, 4, 4) and intrinsics (F, 3, 3) of one smooth handheld scan.

    first_hit: ray caster (origins, directions) -> (face index, t); when given, the camera looks
    at objects that are actually visible from the path, not hidden behind a wall corner.
    max_turn_deg: bound on the rotation between consecutive frames (None: unbounded, version 1).
    """
    positions = _smooth_positions(rng, scene, frames)
    centers = np.array([o.center for o in scene.objects])
    n_targets = max(3, frames // 6)
    target_control = []
    for k in range(n_targets):
        anchor = positions[min(frames - 1, round(k * (frames - 1) / max(1, n_targets - 1)))]
        horizontal = np.linalg.norm(centers[:, :2] - anchor[:2], axis=1)
        good = np.flatnonzero((horizontal > 1.0) & (horizontal < 4.5))
        seen = _visible_objects(scene, anchor, good, first_hit)
        good = seen if len(seen) else good
        pick = good[int(rng.integers(len(good)))] if len(good) else int(np.argmax(horizontal))
        target_control.append(centers[pick] + rng.normal(scale=0.15, size=3))
    target_control = np.array(target_control)
    t_control = np.linspace(0, 1, n_targets)
    targets = CubicSpline(t_control, target_control, bc_type="natural")(np.linspace(0, 1, frames))
    too_close = np.linalg.norm(targets[:, :2] - positions[:, :2], axis=1) < 0.6
    targets[too_close, :2] = positions[too_close, :2] + np.array([1.0, 0.0])  # never look straight down

    roll = np.interp(np.linspace(0, 1, frames), np.linspace(0, 1, 4), rng.normal(scale=0.05, size=4))
    c2w = np.stack([look_at_c2w(positions[i], targets[i], roll[i]) for i in range(frames)])
    if max_turn_deg is not None:
        c2w = limit_turns(c2w, max_turn_deg)

    fov = np.deg2rad(rng.uniform(50.0, 90.0))
    zoom = np.ones(frames)
    if rng.random() < 0.3:  # a smooth zoom: per-frame focal length
        zoom = np.interp(np.linspace(0, 1, frames), [0, 0.5, 1], rng.uniform(0.85, 1.15, size=3))
    focal = width / 2 / np.tan(fov / 2) * zoom
    cx = (width - 1) / 2 + rng.uniform(-0.02, 0.02) * width
    cy = (height - 1) / 2 + rng.uniform(-0.02, 0.02) * height
    intrinsics = np.zeros((frames, 3, 3))
    intrinsics[:, 0, 0], intrinsics[:, 1, 1] = focal, focal
    intrinsics[:, 0, 2], intrinsics[:, 1, 2], intrinsics[:, 2, 2] = cx, cy, 1.0
    return c2w, intrinsics
