"""Scene layout: a room filled with 8-30 furniture instances, some standing on others.

The result is one triangle soup with per-face semantic id, instance id and material index, plus the
footprints that the camera path must avoid and the lights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pano3d.data.synth.classes import class_id
from pano3d.data.synth.objects import BUILDERS, SMALL_ON_SURFACES, ObjectModel, Part, SupportSurface
from pano3d.data.synth.room import Room, build_room
from pano3d.data.synth.textures import MaterialTable

# room type -> floor object class -> weight; against-wall classes are placed with their back to a wall
ROOM_TYPES: dict[str, dict[str, float]] = {
    "living": {
        "sofa": 2,
        "table": 2,
        "chair": 2,
        "shelf": 2,
        "cabinet": 1,
        "lamp": 1.5,
        "plant": 1.5,
        "box": 1,
    },
    "bedroom": {
        "bed": 1.5,
        "cabinet": 2,
        "shelf": 1,
        "chair": 1,
        "table": 1,
        "lamp": 1,
        "box": 1.5,
        "plant": 1,
    },
    "office": {
        "table": 3,
        "chair": 3,
        "shelf": 2,
        "cabinet": 2,
        "box": 2,
        "plant": 1,
        "lamp": 0.5,
        "sofa": 0.5,
    },
    "bathroom": {"toilet": 1.5, "sink": 2, "cabinet": 1, "shelf": 1, "box": 1, "plant": 0.7, "lamp": 0.3},
}
AGAINST_WALL = {"sofa", "bed", "cabinet", "shelf", "toilet", "sink"}
MAX_PER_CLASS = {"bed": 2, "sofa": 2, "toilet": 2}


@dataclass
class PlacedObject:
    instance_id: int
    class_name: str
    footprint: np.ndarray  # (4, 2) world corners
    bottom: float
    top: float
    center: np.ndarray  # (3,) world centre of the bounding box


@dataclass
class Light:
    position: np.ndarray  # (3,)
    color: np.ndarray  # (3,) linear RGB intensity


@dataclass
class SceneGeometry:
    """Triangle soup of the whole scene.

    vertices (V, 3) float64 world metres (z up); faces (T, 3) int64; face_semantic (T,) index into
    SYNTH_CLASSES; face_instance (T,) scene instance id (0 for stuff); face_material (T,) row of `materials`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_semantic: np.ndarray
    face_instance: np.ndarray
    face_material: np.ndarray
    materials: MaterialTable
    room: Room
    objects: list[PlacedObject]
    lights: list[Light]
    ambient: float
    room_type: str

    @property
    def instance_classes(self) -> dict[int, int]:
        """Instance id -> semantic id, for every thing instance."""
        return {o.instance_id: class_id(o.class_name) for o in self.objects}


def _rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rect_corners(center_xy, size_xy, yaw: float) -> np.ndarray:
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ _rotation_z(yaw)[:2, :2].T + np.asarray(center_xy)


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads (4, 2)."""
    for quad in (a, b):
        for i in range(4):
            edge = quad[(i + 1) % 4] - quad[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


class _Layout:
    def __init__(self, rng: np.random.Generator, room: Room):
        self.rng = rng
        self.room = room
        self.objects: list[PlacedObject] = []
        self.parts: list[tuple[str, int, Part]] = []  # (class name, instance id, part in world frame)
        self.supports: list[tuple[SupportSurface, np.ndarray, float, list[np.ndarray]]] = []

    def _fits_floor(self, corners: np.ndarray) -> bool:
        if not self.room.contains(corners).all() or (self.room.wall_distance(corners) < 0.01).any():
            return False
        blocked = [o.footprint for o in self.objects if o.bottom < 0.05] + self.room.reserved
        return not any(rectangles_overlap(corners, other) for other in blocked)

    def _add(self, model: ObjectModel, center_xy, bottom: float, yaw: float, corners: np.ndarray) -> None:
        instance_id = len(self.objects) + 1
        rot = _rotation_z(yaw)
        offset = np.array([center_xy[0], center_xy[1], bottom])
        for part in model.parts:
            world = Part(part.vertices @ rot.T + offset, part.faces, part.material)
            self.parts.append((model.class_name, instance_id, world))
        center = np.array([center_xy[0], center_xy[1], bottom + model.height / 2])
        self.objects.append(
            PlacedObject(instance_id, model.class_name, corners, bottom, bottom + model.height, center)
        )
        for support in model.supports:
            support_center = np.asarray(support.center_xy) @ rot[:2, :2].T + np.asarray(center_xy)
            world_support = SupportSurface(
                bottom + support.height, tuple(support_center), support.size_xy, support.clearance
            )
            self.supports.append((world_support, support_center, yaw, []))

    def place_on_floor(self, model: ObjectModel, tries: int = 40) -> bool:
        rng = self.rng
        for _ in range(tries):
            if model.class_name in AGAINST_WALL:
                start, end = self.room.walls[int(rng.integers(len(self.room.walls)))]
                length = float(np.linalg.norm(end - start))
                if length < model.size_xy[0] + 0.1:
                    continue
                direction = (end - start) / length
                inward = np.array([-direction[1], direction[0]])
                along = rng.uniform(model.size_xy[0] / 2 + 0.05, length - model.size_xy[0] / 2 - 0.05)
                center = start + direction * along + inward * (model.size_xy[1] / 2 + 0.02)
                yaw = float(
                    np.arctan2(direction[1], direction[0]) + np.pi
                )  # local +y (back) towards the wall
            else:
                x0, y0, x1, y1 = self.room.rectangles[int(rng.integers(len(self.room.rectangles)))]
                center = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
                yaw = (
                    float(rng.uniform(0, 2 * np.pi))
                    if rng.random() < 0.5
                    else float(rng.integers(4) * np.pi / 2)
                )
            corners = _rect_corners(center, model.size_xy, yaw)
            if self._fits_floor(corners):
                self._add(model, center, 0.0, yaw, corners)
                return True
        return False

    def place_chairs_around(self, table: PlacedObject, count: int) -> int:
        """Chairs facing the table from its sides (several instances of one class, close together)."""
        placed = 0
        center = table.footprint.mean(axis=0)
        edges = [(table.footprint[i] + table.footprint[(i + 1) % 4]) / 2 for i in range(4)]
        for k in self.rng.permutation(4)[:count]:
            outward = edges[k] - center
            outward /= np.linalg.norm(outward)
            chair = BUILDERS["chair"](self.rng, False)
            position = edges[k] + outward * (chair.size_xy[1] / 2 - 0.05)
            yaw = float(np.arctan2(outward[1], outward[0]) - np.pi / 2)  # back (+y) away from the table
            corners = _rect_corners(position, chair.size_xy, yaw)
            if self._fits_floor(corners):
                self._add(chair, position, 0.0, yaw, corners)
                placed += 1
        return placed

    def place_on_support(self, model: ObjectModel, tries: int = 10) -> bool:
        rng = self.rng
        candidates = [
            s
            for s in self.supports
            if s[0].clearance >= model.height + 0.02
            and s[0].size_xy[0] >= model.size_xy[0]
            and s[0].size_xy[1] >= model.size_xy[1]
        ]
        if not candidates:
            return False
        for _ in range(tries):
            support, support_center, support_yaw, occupied = candidates[int(rng.integers(len(candidates)))]
            free_x = (support.size_xy[0] - model.size_xy[0]) / 2
            free_y = (support.size_xy[1] - model.size_xy[1]) / 2
            local = np.array([rng.uniform(-free_x, free_x), rng.uniform(-free_y, free_y)])
            center = local @ _rotation_z(support_yaw)[:2, :2].T + support_center
            yaw = support_yaw + (np.pi if model.class_name == "monitor" and rng.random() < 0.2 else 0.0)
            corners = _rect_corners(center, model.size_xy, yaw)
            if any(rectangles_overlap(corners, other) for other in occupied):
                continue
            occupied.append(corners)
            self._add(model, center, support.height, yaw, corners)
            return True
        return False


def _assemble(room: Room, layout: _Layout) -> tuple[np.ndarray, ...]:
    all_parts = [(name, 0, part) for name, part in room.stuff] + layout.parts
    materials, material_index = [], {}
    vertices, faces, sem, inst, mat = [], [], [], [], []
    offset = 0
    for name, instance_id, part in all_parts:
        key = id(part.material)
        if key not in material_index:
            material_index[key] = len(materials)
            materials.append(part.material)
        vertices.append(part.vertices)
        faces.append(part.faces + offset)
        offset += len(part.vertices)
        n = len(part.faces)
        sem.append(np.full(n, class_id(name)))
        inst.append(np.full(n, instance_id))
        mat.append(np.full(n, material_index[key]))
    return (
        np.concatenate(vertices),
        np.concatenate(faces),
        np.concatenate(sem),
        np.concatenate(inst),
        np.concatenate(mat),
        MaterialTable(materials),
    )


def build_scene(rng: np.random.Generator) -> SceneGeometry:
    """Random room with 8-30 thing instances; deterministic given the generator state."""
    room = build_room(rng)
    room_type = list(ROOM_TYPES)[int(rng.integers(len(ROOM_TYPES)))]
    weights = ROOM_TYPES[room_type]
    names = list(weights)
    probs = np.array([weights[n] for n in names], dtype=np.float64)
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in room.rectangles)
    target = int(np.clip(round(area * rng.uniform(0.6, 1.3)), 8, 30))
    layout = _Layout(rng, room)
    counts: dict[str, int] = {}
    for _ in range(200):
        if len(layout.objects) >= target:
            break
        if layout.supports and rng.random() < 0.4:
            small = SMALL_ON_SURFACES[int(rng.integers(len(SMALL_ON_SURFACES)))]
            if small == "monitor" and room_type == "bathroom":
                continue
            layout.place_on_support(BUILDERS[small](rng, True))
            continue
        name = names[int(rng.choice(len(names), p=probs / probs.sum()))]
        if counts.get(name, 0) >= MAX_PER_CLASS.get(name, 99):
            continue
        if layout.place_on_floor(BUILDERS[name](rng, False)):
            counts[name] = counts.get(name, 0) + 1
            if name == "table" and rng.random() < 0.7:
                layout.place_chairs_around(layout.objects[-1], int(rng.integers(1, 5)))
    for _ in range(100):  # small rooms: fill up with small boxes until the minimum count
        if len(layout.objects) >= 8:
            break
        if not (layout.supports and layout.place_on_support(BUILDERS["box"](rng, True))):
            layout.place_on_floor(BUILDERS["box"](rng, True))

    vertices, faces, sem, inst, mat, table = _assemble(room, layout)
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        x0, y0, x1, y1 = room.rectangles[int(rng.integers(len(room.rectangles)))]
        # 0.5 m from the walls; a part of the floor plan narrower than 1 m gets a quarter of its width
        mx, my = (0.5 if x1 - x0 >= 1 else (x1 - x0) / 4), (0.5 if y1 - y0 >= 1 else (y1 - y0) / 4)
        position = np.array([rng.uniform(x0 + mx, x1 - mx), rng.uniform(y0 + my, y1 - my), room.height - 0.3])
        warmth = rng.uniform(-0.1, 0.1)
        lights.append(Light(position, rng.uniform(1.2, 2.2) * np.array([1 + warmth, 1.0, 1 - warmth])))
    return SceneGeometry(
        vertices,
        faces,
        sem,
        inst,
        mat,
        table,
        room,
        layout.objects,
        lights,
        ambient=float(rng.uniform(0.2, 0.35)),
        room_type=room_type,
    )
