"""One procedural scene in memory: `generate_scene(seed, frames, size) -> SceneData`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from pano3d.data.synth.classes import CLASS_NAMES, CLASS_SET_VERSION, THING_CLASSES
from pano3d.data.synth.render import Renderer
from pano3d.data.synth.scene import SceneGeometry, build_scene
from pano3d.data.synth.textures import albedo
from pano3d.data.synth.trajectory import camera_path
from pano3d.errors import UserError

GENERATOR_VERSION = "pano3d-synth-2"
# version -> the bound on the rotation between consecutive frames [degrees] (trajectory.py); every
# version stays reproducible: version 1 (no bound) gives the arrays it always gave
MAX_TURN_DEG = {"pano3d-synth-1": None, "pano3d-synth-2": 15.0}
DEFAULT_FRAMES = 24
DEFAULT_SIZE = (224, 224)


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene `index` of a dataset generated with `seed` (independent streams per scene)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


@dataclass
class SceneMesh:
    """Dense labelled mesh. vertices (V, 3) float32 metres; faces (T, 3) int32; colors (V, 3) uint8;
    semantic (V,) int64 index into the class list (-1 = unlabelled); instance (V,) int64 (0 = none)."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray


@dataclass
class SceneData:
    """A rendered scene, all arrays in memory (nothing touches the disk).

    images (F, H, W, 3) uint8; depth (F, H, W) float32 z-depth in metres (0 = invalid);
    intrinsics (F, 3, 3) float64; camera_poses (F, 4, 4) float64 camera-to-world, OpenCV axes;
    semantic (F, H, W) int64 index into `class_names` (-1 = unlabelled);
    instance (F, H, W) int64 scene instance id (0 = stuff / none), consistent across frames;
    instance_classes: instance id -> semantic id of every thing instance.
    """

    name: str
    seed: int
    images: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    camera_poses: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    instance_classes: dict[int, int]
    geometry: SceneGeometry
    class_names: list[str] = field(default_factory=lambda: list(CLASS_NAMES))
    thing_classes: list[bool] = field(default_factory=lambda: list(THING_CLASSES))
    generator_version: str = GENERATOR_VERSION
    class_set_version: str = CLASS_SET_VERSION

    def dense_mesh(self, max_edge: float = 0.1) -> SceneMesh:
        """Subdivided scene mesh with per-vertex labels, like ScanNet's `_vh_clean_2.labels.ply`.

        Stuff is subdivided to edges <= `max_edge`; each thing instance to edges <= its size / 20
        (at least 2 cm), so even small objects have hundreds of vertices for vertex-based metrics.
        """
        geo = self.geometry
        vertices, faces, semantic, instance, material = [], [], [], [], []
        offset = 0
        for instance_id in np.unique(geo.face_instance):
            selected = np.flatnonzero(geo.face_instance == instance_id)
            used, local_faces = np.unique(geo.faces[selected], return_inverse=True)
            local_vertices = geo.vertices[used]
            edge = max_edge
            if instance_id != 0:
                diagonal = float(np.linalg.norm(local_vertices.max(axis=0) - local_vertices.min(axis=0)))
                edge = float(np.clip(diagonal / 20, 0.02, max_edge))
            new_vertices, new_faces, parent = trimesh.remesh.subdivide_to_size(
                local_vertices, local_faces.reshape(-1, 3), max_edge=edge, max_iter=16, return_index=True
            )
            vertex_parent = np.zeros(len(new_vertices), dtype=np.int64)
            vertex_parent[new_faces.ravel()] = np.repeat(selected[parent], 3)
            vertices.append(new_vertices)
            faces.append(new_faces + offset)
            offset += len(new_vertices)
            semantic.append(geo.face_semantic[vertex_parent])
            instance.append(geo.face_instance[vertex_parent])
            material.append(geo.face_material[vertex_parent])
        vertices = np.concatenate(vertices)
        colors = albedo(vertices, np.concatenate(material), geo.materials) ** (1 / 2.2)
        return SceneMesh(
            vertices=vertices.astype(np.float32),
            faces=np.concatenate(faces).astype(np.int32),
            colors=np.round(colors * 255).astype(np.uint8),
            semantic=np.concatenate(semantic).astype(np.int64),
            instance=np.concatenate(instance).astype(np.int64),
        )


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H); UserError for anything else."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise UserError(f"--size {text!r} is not WIDTHxHEIGHT, e.g. 224x224")
    width, height = int(parts[0]), int(parts[1])
    if not (8 <= width <= 4096 and 8 <= height <= 4096):
        raise UserError(f"--size {text!r}: width and height must be between 8 and 4096 pixels")
    return width, height


def scene_layout(
    seed: int,
    frames: int = DEFAULT_FRAMES,
    size: tuple[int, int] = DEFAULT_SIZE,
    shadows: bool = True,
    version: str = GENERATOR_VERSION,
) -> tuple[SceneGeometry, Renderer, np.ndarray, np.ndarray]:
    """Everything of `generate_scene` but the rendering: (geometry, renderer, camera-to-world poses
    (F, 4, 4), intrinsics (F, 3, 3)); the poses are those `generate_scene` renders (~0.2 s a scene)."""
    if frames < 1:
        raise UserError(f"frames must be >= 1, got {frames}")
    if version not in MAX_TURN_DEG:
        raise UserError(f"unknown generator version {version!r}; known: {', '.join(MAX_TURN_DEG)}")
    width, height = size
    rng = np.random.default_rng(int(seed))
    geometry = build_scene(rng)
    renderer = Renderer(geometry, shadows=shadows, exposure=float(rng.uniform(0.9, 1.2)))
    c2w, intrinsics = camera_path(
        rng, geometry, frames, width, height,
        first_hit=renderer.caster.first_hit, max_turn_deg=MAX_TURN_DEG[version],
    )  # fmt: skip
    return geometry, renderer, c2w, intrinsics


def generate_scene(
    seed: int,
    frames: int = DEFAULT_FRAMES,
    size: tuple[int, int] = DEFAULT_SIZE,
    name: str | None = None,
    shadows: bool = True,
    threads: int | None = None,
    version: str = GENERATOR_VERSION,
) -> SceneData:
    """Build, lay out and render one random scene; the same arguments always give identical arrays.

    size is (width, height) in pixels. threads: frames rendered at once (None: one per usable CPU,
    at most 4); the arrays do not depend on it. version: a key of `MAX_TURN_DEG` (recorded in the
    scene's meta.json as `generator_version`).
    """
    width, height = size
    geometry, renderer, c2w, intrinsics = scene_layout(seed, frames, size, shadows, version)
    rendered = renderer.render_many(c2w, intrinsics, width, height, threads)
    return SceneData(
        name=name or f"synth_{int(seed):010d}",
        seed=int(seed),
        images=np.stack([f.rgb for f in rendered]),
        depth=np.stack([f.depth for f in rendered]),
        intrinsics=intrinsics,
        camera_poses=c2w,
        semantic=np.stack([f.semantic for f in rendered]),
        instance=np.stack([f.instance for f in rendered]),
        instance_classes=geometry.instance_classes,
        geometry=geometry,
        generator_version=version,
    )
