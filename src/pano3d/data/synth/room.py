"""Room shells: rectangular or L-shaped floor plans with walls, floor, ceiling, windows, doors, rugs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pano3d.data.synth.objects import Part, _box
from pano3d.data.synth.textures import (
    PATTERN_BLOTCHES,
    PATTERN_CHECKS,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    PATTERN_WOOD,
    random_material,
)


@dataclass
class Room:
    """A room with a floor plan polygon (counter-clockwise, metres, z up) and its stuff parts."""

    polygon: np.ndarray  # (P, 2) corners, counter-clockwise
    rectangles: list[tuple[float, float, float, float]]  # disjoint (x0, y0, x1, y1) covering the floor
    height: float
    stuff: list[tuple[str, Part]] = field(default_factory=list)  # (class name, part)
    reserved: list[np.ndarray] = field(default_factory=list)  # (4, 2) footprints kept free (doorways)

    @property
    def walls(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Wall segments (start, end) in floor-plan coordinates."""
        p = self.polygon
        return [(p[i], p[(i + 1) % len(p)]) for i in range(len(p))]

    def contains(self, points_xy: np.ndarray) -> np.ndarray:
        """(M, 2) -> (M,) bool: inside the floor plan."""
        inside = np.zeros(len(points_xy), dtype=bool)
        for x0, y0, x1, y1 in self.rectangles:
            inside |= (
                (points_xy[:, 0] >= x0)
                & (points_xy[:, 0] <= x1)
                & (points_xy[:, 1] >= y0)
                & (points_xy[:, 1] <= y1)
            )
        return inside

    def wall_distance(self, points_xy: np.ndarray) -> np.ndarray:
        """(M, 2) -> (M,) distance to the nearest wall segment."""
        best = np.full(len(points_xy), np.inf)
        for a, b in self.walls:
            ab = b - a
            t = np.clip(((points_xy - a) @ ab) / (ab @ ab), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(points_xy - (a + t[:, None] * ab), axis=1))
        return best


def _floor_plan(rng: np.random.Generator) -> tuple[np.ndarray, list[tuple[float, float, float, float]]]:
    width, length = rng.uniform(3.2, 7.0), rng.uniform(3.2, 8.0)
    if rng.random() < 0.5:
        polygon = np.array([[0, 0], [width, 0], [width, length], [0, length]], dtype=np.float64)
        return polygon, [(0.0, 0.0, width, length)]
    cut_x, cut_y = width * rng.uniform(0.3, 0.5), length * rng.uniform(0.3, 0.5)
    polygon = np.array(
        [
            [0, 0],
            [width, 0],
            [width, length - cut_y],
            [width - cut_x, length - cut_y],
            [width - cut_x, length],
            [0, length],
        ],
        dtype=np.float64,
    )
    return polygon, [(0.0, 0.0, width, length - cut_y), (0.0, length - cut_y, width - cut_x, length)]


def _quad(corners: np.ndarray, material) -> Part:
    """A planar quad from 4 corners in order. corners (4, 3)."""
    return Part(np.asarray(corners, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]]), material)


def _wall_panel(start, end, along0, along1, z0, z1, offset, thickness, material) -> Part:
    """A thin box on the wall from `start` to `end`, between fractions along0..along1, heights z0..z1."""
    direction = (end - start) / np.linalg.norm(end - start)
    inward = np.array([-direction[1], direction[0]])  # polygon is counter-clockwise
    a, b = start + direction * along0, start + direction * along1
    center_xy = (a + b) / 2 + inward * (offset + thickness / 2)
    length = float(np.linalg.norm(b - a))
    part = _box((length, thickness, z1 - z0), (0.0, 0.0, 0.0), material)
    yaw = np.arctan2(direction[1], direction[0])
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    part.vertices = part.vertices @ rot.T + [center_xy[0], center_xy[1], (z0 + z1) / 2]
    return part


def build_room(rng: np.random.Generator) -> Room:
    """Random room: shell (wall, floor, ceiling) and 1-4 windows / doors, maybe a rug."""
    polygon, rectangles = _floor_plan(rng)
    room = Room(polygon, rectangles, height=float(rng.uniform(2.4, 3.2)))
    h = room.height
    wall_mat = random_material(
        rng, ("plaster", "painted"), (PATTERN_PLAIN, PATTERN_BLOTCHES, PATTERN_STRIPES)
    )
    floor_mat = random_material(
        rng,
        ("wood", "painted", "dark", "fabric"),
        (PATTERN_WOOD, PATTERN_CHECKS, PATTERN_BLOTCHES, PATTERN_STRIPES),
    )
    ceiling_mat = random_material(rng, ("plaster", "ceramic"), (PATTERN_PLAIN, PATTERN_BLOTCHES))
    for start, end in room.walls:
        corners = [[*start, 0.0], [*end, 0.0], [*end, h], [*start, h]]
        room.stuff.append(("wall", _quad(np.array(corners), wall_mat)))
    for x0, y0, x1, y1 in rectangles:
        room.stuff.append(
            ("floor", _quad(np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]]), floor_mat))
        )
        room.stuff.append(
            ("ceiling", _quad(np.array([[x0, y0, h], [x0, y1, h], [x1, y1, h], [x1, y0, h]]), ceiling_mat))
        )

    used: dict[int, list[tuple[float, float]]] = {}
    n_openings = int(rng.integers(1, 5))
    has_door = False
    for _ in range(n_openings * 4):
        if sum(len(v) for v in used.values()) >= n_openings:
            break
        wall_index = int(rng.integers(len(room.walls)))
        start, end = room.walls[wall_index]
        wall_length = float(np.linalg.norm(end - start))
        is_door = not has_door or rng.random() < 0.25
        width = rng.uniform(0.8, 0.95) if is_door else rng.uniform(0.6, 1.6)
        if wall_length < width + 0.6:
            continue
        a = rng.uniform(0.3, wall_length - width - 0.3)
        if any(a < b1 + 0.2 and a + width > b0 - 0.2 for b0, b1 in used.get(wall_index, [])):
            continue
        used.setdefault(wall_index, []).append((a, a + width))
        if is_door:
            has_door = True
            material = random_material(
                rng, ("wood", "painted", "dark"), (PATTERN_WOOD, PATTERN_PLAIN, PATTERN_STRIPES)
            )
            room.stuff.append(
                ("door", _wall_panel(start, end, a, a + width, 0.0, min(2.1, h - 0.1), 0.005, 0.04, material))
            )
            direction = (end - start) / wall_length
            inward = np.array([-direction[1], direction[0]])
            p0, p1 = start + direction * a, start + direction * (a + width)
            room.reserved.append(np.array([p0, p1, p1 + inward * 0.9, p0 + inward * 0.9]))
        else:
            sill = rng.uniform(0.7, 1.0)
            top = min(h - 0.15, sill + rng.uniform(0.8, 1.4))
            material = random_material(
                rng, ("painted", "ceramic", "metal"), (PATTERN_BLOTCHES, PATTERN_STRIPES, PATTERN_PLAIN)
            )
            room.stuff.append(
                ("window", _wall_panel(start, end, a, a + width, sill, top, 0.005, 0.03, material))
            )

    if rng.random() < 0.7:
        x0, y0, x1, y1 = rectangles[0]
        rw, rl = rng.uniform(1.0, min(3.0, x1 - x0 - 0.6)), rng.uniform(0.8, min(2.5, y1 - y0 - 0.6))
        cx, cy = (
            rng.uniform(x0 + 0.3 + rw / 2, x1 - 0.3 - rw / 2),
            rng.uniform(y0 + 0.3 + rl / 2, y1 - 0.3 - rl / 2),
        )
        material = random_material(
            rng, ("fabric", "painted", "dark"), (PATTERN_STRIPES, PATTERN_CHECKS, PATTERN_BLOTCHES)
        )
        room.stuff.append(("rug", _box((rw, rl, 0.01), (cx, cy, 0.005), material)))
    return room
