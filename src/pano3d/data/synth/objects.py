"""Furniture built from primitives (boxes, cylinders, cones, ellipsoids) with random proportions.

Every builder returns an `ObjectModel` in its local frame: z up, the footprint centred on the origin,
the bottom at z = 0. Scene layout (`scene.py`) rotates and places it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from pano3d.data.synth.textures import (
    PATTERN_BLOTCHES,
    PATTERN_CHECKS,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    PATTERN_WOOD,
    Material,
    random_material,
)


@dataclass
class Part:
    """One primitive: vertices (V, 3) metres, faces (T, 3), one material."""

    vertices: np.ndarray
    faces: np.ndarray
    material: Material


@dataclass(frozen=True)
class SupportSurface:
    """A horizontal rectangle (local frame) where small objects can stand."""

    height: float
    center_xy: tuple[float, float]
    size_xy: tuple[float, float]
    clearance: float  # free height above the surface


@dataclass
class ObjectModel:
    class_name: str
    parts: list[Part]
    size_xy: tuple[float, float]  # footprint extents along local x and y
    height: float
    supports: list[SupportSurface] = field(default_factory=list)


def _box(size, center, material: Material) -> Part:
    mesh = trimesh.creation.box(extents=size, transform=trimesh.transformations.translation_matrix(center))
    return Part(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), material)


def _cylinder(radius, height, bottom_center, material: Material, top_radius=None, sections=16) -> Part:
    if top_radius is None:
        mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
        mesh.apply_translation(np.asarray(bottom_center, dtype=np.float64) + [0.0, 0.0, height / 2])
    else:  # a truncated cone: scale the top ring of a cylinder
        mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
        vertices = np.array(mesh.vertices)
        top = vertices[:, 2] > 0
        vertices[top, :2] *= top_radius / radius
        vertices += np.asarray(bottom_center, dtype=np.float64) + [0.0, 0.0, height / 2]
        mesh = trimesh.Trimesh(vertices, mesh.faces, process=False)
    return Part(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), material)


def _ellipsoid(radii, center, material: Material) -> Part:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    vertices = np.asarray(mesh.vertices) * np.asarray(radii) + np.asarray(center)
    return Part(vertices, np.asarray(mesh.faces, dtype=np.int64), material)


def _legs(rng, half_x, half_y, height, thickness, material: Material, round_legs: bool) -> list[Part]:
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (half_x - thickness), sy * (half_y - thickness)
            if round_legs:
                parts.append(_cylinder(thickness / 2, height, (x, y, 0.0), material, sections=8))
            else:
                parts.append(_box((thickness, thickness, height), (x, y, height / 2), material))
    return parts


ALL_PATTERNS = (PATTERN_PLAIN, PATTERN_STRIPES, PATTERN_CHECKS, PATTERN_WOOD, PATTERN_BLOTCHES)
SOLID = ("wood", "painted", "metal", "dark", "fabric")


def build_chair(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.55)
    seat_h, seat_t = rng.uniform(0.42, 0.5), 0.05
    back_h = rng.uniform(0.3, 0.55)
    frame = random_material(rng, SOLID)
    seat = random_material(rng, ("fabric", "wood", "painted", "dark")) if rng.random() < 0.6 else frame
    parts = _legs(rng, w / 2, d / 2, seat_h - seat_t, 0.04, frame, round_legs=rng.random() < 0.4)
    parts.append(_box((w, d, seat_t), (0, 0, seat_h - seat_t / 2), seat))
    parts.append(_box((w, 0.05, back_h), (0, d / 2 - 0.025, seat_h + back_h / 2), seat))
    return ObjectModel("chair", parts, (w, d), seat_h + back_h)


def build_table(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0)
    h, t = rng.uniform(0.68, 0.78), rng.uniform(0.03, 0.06)
    top = random_material(rng, ("wood", "painted", "dark", "metal"))
    legs = top if rng.random() < 0.5 else random_material(rng, SOLID)
    parts = _legs(rng, w / 2, d / 2, h - t, rng.uniform(0.04, 0.07), legs, round_legs=rng.random() < 0.4)
    parts.append(_box((w, d, t), (0, 0, h - t / 2), top))
    support = SupportSurface(h, (0.0, 0.0), (w - 0.1, d - 0.1), clearance=1.0)
    return ObjectModel("table", parts, (w, d), h, [support])


def build_sofa(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d = rng.uniform(1.4, 2.4), rng.uniform(0.8, 1.0)
    seat_h, back_h, arm_w = rng.uniform(0.38, 0.48), rng.uniform(0.35, 0.5), rng.uniform(0.12, 0.25)
    fabric = random_material(rng, ("fabric", "dark", "painted"))
    cushion = fabric if rng.random() < 0.5 else random_material(rng, ("fabric", "painted"))
    parts = [
        _box((w, d, seat_h - 0.12), (0, 0, (seat_h - 0.12) / 2), fabric),
        _box((w - 2 * arm_w, d - 0.2, 0.12), (0, -0.1, seat_h - 0.06), cushion),
        _box((w, 0.2, back_h + seat_h), (0, d / 2 - 0.1, (back_h + seat_h) / 2), fabric),
    ]
    for sx in (-1, 1):
        parts.append(_box((arm_w, d, seat_h + 0.18), (sx * (w - arm_w) / 2, 0, (seat_h + 0.18) / 2), fabric))
    return ObjectModel("sofa", parts, (w, d), seat_h + back_h)


def build_bed(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.2)
    frame_h, mattress_h = rng.uniform(0.2, 0.35), rng.uniform(0.15, 0.25)
    frame = random_material(rng, ("wood", "painted", "dark", "metal"))
    sheet = random_material(rng, ("fabric", "painted", "ceramic"))
    head_h = rng.uniform(0.4, 0.9)
    parts = [
        _box((w, length, frame_h), (0, 0, frame_h / 2), frame),
        _box((w - 0.05, length - 0.1, mattress_h), (0, -0.02, frame_h + mattress_h / 2), sheet),
        _box((w, 0.06, frame_h + head_h), (0, length / 2 - 0.03, (frame_h + head_h) / 2), frame),
    ]
    pillow = random_material(rng, ("fabric", "ceramic"))
    n_pillows = 1 if w < 1.2 else 2
    for k in range(n_pillows):
        x = (k - (n_pillows - 1) / 2) * w / 2
        parts.append(
            _box(
                (w / n_pillows - 0.15, 0.35, 0.1), (x, length / 2 - 0.3, frame_h + mattress_h + 0.05), pillow
            )
        )
    return ObjectModel("bed", parts, (w, length), frame_h + head_h)


def build_cabinet(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d, h = rng.uniform(0.5, 1.4), rng.uniform(0.35, 0.6), rng.uniform(0.6, 1.3)
    body = random_material(rng, ("wood", "painted", "dark", "metal"))
    handle = random_material(rng, ("metal", "dark"), (PATTERN_PLAIN,))
    parts = [_box((w, d, h), (0, 0, h / 2), body)]
    n_doors = int(rng.integers(1, 4))
    for k in range(n_doors):
        x = -w / 2 + (k + 0.5) * w / n_doors
        parts.append(_box((0.02, 0.02, 0.12), (x, -d / 2 - 0.01, h * 0.7), handle))
    return ObjectModel(
        "cabinet", parts, (w, d), h, [SupportSurface(h, (0.0, 0.0), (w - 0.05, d - 0.05), 1.0)]
    )


def build_shelf(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d, h = rng.uniform(0.6, 1.4), rng.uniform(0.3, 0.45), rng.uniform(1.2, 2.0)
    board = random_material(rng, ("wood", "painted", "dark", "metal"))
    t = 0.03
    parts = [
        _box((t, d, h), (-w / 2 + t / 2, 0, h / 2), board),
        _box((t, d, h), (w / 2 - t / 2, 0, h / 2), board),
        _box((w, 0.015, h), (0, d / 2 - 0.0075, h / 2), board),
    ]
    n_boards = int(rng.integers(3, 6))
    levels = np.linspace(0.05, h - t, n_boards)
    supports = []
    for z in levels:
        parts.append(_box((w - 2 * t, d - 0.015, t), (0, -0.0075, z + t / 2), board))
    gap = levels[1] - levels[0]
    for z in levels:
        clearance = gap - t - 0.02 if z < levels[-1] else 1.0
        supports.append(
            SupportSurface(float(z + t), (0.0, 0.0), (w - 2 * t - 0.04, d - 0.06), float(clearance))
        )
    return ObjectModel("shelf", parts, (w, d), h, supports)


def build_lamp(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    h = rng.uniform(0.3, 0.55) if small else rng.uniform(1.2, 1.7)
    base_r = rng.uniform(0.06, 0.1) if small else rng.uniform(0.12, 0.2)
    shade_r = rng.uniform(0.1, 0.18) if small else rng.uniform(0.18, 0.28)
    shade_h = rng.uniform(0.12, 0.2) if small else rng.uniform(0.2, 0.32)
    metal = random_material(rng, ("metal", "dark", "wood", "painted"))
    shade = random_material(rng, ("fabric", "painted", "ceramic"))
    parts = [
        _cylinder(base_r, 0.03, (0, 0, 0), metal),
        _cylinder(0.012 if small else 0.02, h - shade_h, (0, 0, 0.03), metal, sections=8),
        _cylinder(shade_r, shade_h, (0, 0, h - shade_h), shade, top_radius=shade_r * rng.uniform(0.5, 0.9)),
    ]
    return ObjectModel("lamp", parts, (2 * max(base_r, shade_r),) * 2, h)


def build_box(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    scale = (0.12, 0.35) if small else (0.25, 0.7)
    w, d, h = rng.uniform(*scale), rng.uniform(*scale), rng.uniform(scale[0] * 0.6, scale[1])
    material = random_material(rng, ("wood", "painted", "fabric", "dark", "plaster"), ALL_PATTERNS)
    parts = [_box((w, d, h), (0, 0, h / 2), material)]
    if rng.random() < 0.4:  # a lid, slightly wider
        lid = random_material(rng, ("painted", "dark", "metal"))
        parts.append(_box((w + 0.02, d + 0.02, 0.03), (0, 0, h + 0.015), lid))
        h += 0.03
    return ObjectModel("box", parts, (w + 0.02, d + 0.02), h, [SupportSurface(h, (0.0, 0.0), (w, d), 1.0)])


def build_monitor(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, screen_h = rng.uniform(0.4, 0.75), rng.uniform(0.25, 0.45)
    stand_h = rng.uniform(0.08, 0.18)
    body = random_material(rng, ("dark", "metal", "painted"), (PATTERN_PLAIN, PATTERN_BLOTCHES))
    screen = random_material(
        rng, ("dark", "painted", "fabric"), (PATTERN_BLOTCHES, PATTERN_STRIPES, PATTERN_PLAIN)
    )
    base_d = rng.uniform(0.15, 0.22)
    parts = [
        _box((rng.uniform(0.15, 0.3), base_d, 0.02), (0, 0, 0.01), body),
        _box((0.05, 0.03, stand_h), (0, 0.03, 0.02 + stand_h / 2), body),
        _box((w, 0.035, screen_h), (0, 0, 0.02 + stand_h + screen_h / 2), body),
        _box((w - 0.03, 0.004, screen_h - 0.03), (0, -0.019, 0.02 + stand_h + screen_h / 2), screen),
    ]
    return ObjectModel("monitor", parts, (w, base_d), 0.02 + stand_h + screen_h)


def build_plant(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    pot_r = rng.uniform(0.06, 0.1) if small else rng.uniform(0.12, 0.22)
    pot_h = rng.uniform(0.08, 0.14) if small else rng.uniform(0.2, 0.4)
    pot = random_material(rng, ("ceramic", "painted", "dark", "plaster"))
    leaf = random_material(rng, ("leaf",), (PATTERN_BLOTCHES, PATTERN_STRIPES, PATTERN_PLAIN))
    parts = [_cylinder(pot_r, pot_h, (0, 0, 0), pot, top_radius=pot_r * rng.uniform(1.0, 1.3))]
    crown = pot_r * rng.uniform(1.2, 2.0)
    top = pot_h
    for _ in range(int(rng.integers(1, 4))):
        radii = (crown * rng.uniform(0.7, 1.0), crown * rng.uniform(0.7, 1.0), crown * rng.uniform(0.8, 1.6))
        center = (rng.uniform(-0.3, 0.3) * crown, rng.uniform(-0.3, 0.3) * crown, pot_h + radii[2] * 0.9)
        parts.append(_ellipsoid(radii, center, leaf))
        top = max(top, center[2] + radii[2])
    return ObjectModel("plant", parts, (2.6 * crown, 2.6 * crown), top)


def build_toilet(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    ceramic = random_material(rng, ("ceramic", "painted"), (PATTERN_PLAIN, PATTERN_BLOTCHES))
    seat = ceramic if rng.random() < 0.6 else random_material(rng, ("ceramic", "wood", "dark"))
    bowl_r, bowl_h = rng.uniform(0.17, 0.22), rng.uniform(0.36, 0.42)
    tank_w, tank_h = rng.uniform(0.35, 0.45), rng.uniform(0.3, 0.4)
    depth = 2 * bowl_r + 0.2
    parts = [
        _cylinder(bowl_r * 0.7, bowl_h - 0.05, (0, -0.05, 0), ceramic, top_radius=bowl_r),
        _cylinder(bowl_r, 0.05, (0, -0.05, bowl_h - 0.05), seat),
        _box((tank_w, 0.18, tank_h), (0, depth / 2 - 0.09, bowl_h + tank_h / 2 - 0.05), ceramic),
    ]
    return ObjectModel("toilet", parts, (max(tank_w, 2 * bowl_r), depth), bowl_h + tank_h - 0.05)


def build_sink(rng: np.random.Generator, small: bool = False) -> ObjectModel:
    w, d, h = rng.uniform(0.5, 0.9), rng.uniform(0.4, 0.55), rng.uniform(0.75, 0.88)
    vanity = random_material(rng, ("wood", "painted", "dark"))
    ceramic = random_material(rng, ("ceramic",), (PATTERN_PLAIN,))
    metal = random_material(rng, ("metal",), (PATTERN_PLAIN,))
    parts = [
        _box((w, d, h - 0.05), (0, 0, (h - 0.05) / 2), vanity),
        _box((w, d, 0.05), (0, 0, h - 0.025), ceramic),
        _box((w * 0.6, d * 0.55, 0.02), (0, -0.03, h + 0.01), ceramic),
        _cylinder(0.02, 0.2, (0, d / 2 - 0.06, h), metal, sections=8),
        _box((0.03, 0.12, 0.03), (0, d / 2 - 0.12, h + 0.18), metal),
    ]
    return ObjectModel("sink", parts, (w, d), h + 0.2)


BUILDERS: dict[str, Callable[[np.random.Generator, bool], ObjectModel]] = {
    "chair": build_chair,
    "table": build_table,
    "sofa": build_sofa,
    "bed": build_bed,
    "cabinet": build_cabinet,
    "shelf": build_shelf,
    "lamp": build_lamp,
    "box": build_box,
    "monitor": build_monitor,
    "plant": build_plant,
    "toilet": build_toilet,
    "sink": build_sink,
}

# classes of small objects that may stand on support surfaces (tables, shelves, cabinets, boxes)
SMALL_ON_SURFACES = ("box", "monitor", "lamp", "plant")
