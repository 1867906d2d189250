"""Exact rendering by ray casting: one primary ray per pixel centre, Lambert shading, optional shadows.

Embree (the `embreex` package) is used when installed; otherwise trimesh's pure-numpy tracer (slow).
Ray directions are K^-1 [u, v, 1] rotated to the world, so the ray parameter at the hit is the
z-depth along the optical axis, not the ray length. Pixel (u, v) has its centre at integer
coordinates, as in OpenCV.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pano3d.data.synth.scene import SceneGeometry
from pano3d.data.synth.textures import albedo

try:
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    HAVE_EMBREE = True
except ImportError:  # pragma: no cover - exercised only without the optional dependency
    HAVE_EMBREE = False


@dataclass
class Frame:
    """One rendered view. rgb (H, W, 3) uint8; depth (H, W) float32 metres (0 = no hit);
    semantic (H, W) int64 (-1 = no hit); instance (H, W) int64 (0 = stuff / no hit)."""

    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray


class _RayCaster:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.triangles = vertices[faces]
        if HAVE_EMBREE:
            self.scene = rtcore_scene.EmbreeScene()
            TriangleMesh(self.scene, self.triangles.astype(np.float32))
        else:
            import trimesh
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self.mesh = trimesh.Trimesh(vertices, faces, process=False)
            self.intersector = RayMeshIntersector(self.mesh)

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3), (M, 3) -> face index (M,) (-1 = miss), ray parameter t (M,) in units of |direction|."""
        if HAVE_EMBREE:
            result = self.scene.run(origins.astype(np.float32), directions.astype(np.float32), output=1)
            return result["primID"].astype(np.int64), result["tfar"].astype(np.float64)
        face = np.full(len(origins), -1, dtype=np.int64)
        t = np.zeros(len(origins))
        tri, ray, loc = self.intersector.intersects_id(
            origins, directions, multiple_hits=False, return_locations=True
        )
        face[ray] = tri
        t[ray] = np.sum((loc - origins[ray]) * directions[ray], axis=1) / np.sum(directions[ray] ** 2, axis=1)
        return face, t

    def occluded(self, origins: np.ndarray, directions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """(M,) bool: something lies between origin and origin + length * direction."""
        if HAVE_EMBREE:
            hit = self.scene.run(
                origins.astype(np.float32),
                directions.astype(np.float32),
                dists=lengths.astype(np.float32),
                query="OCCLUDED",
            )
            return np.asarray(hit) >= 0
        face, t = self.first_hit(origins, directions)
        return (face >= 0) & (t < lengths)


class Renderer:
    """Renders views of one `SceneGeometry`; build once per scene (it builds the ray-casting BVH)."""

    def __init__(self, scene: SceneGeometry, shadows: bool = True, exposure: float = 1.0):
        self.scene = scene
        self.shadows = shadows
        self.exposure = exposure
        self.caster = _RayCaster(scene.vertices, scene.faces)
        tri = self.caster.triangles
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        lengths = np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        self.face_normals = (normals / lengths).astype(np.float32)

    def render(self, c2w: np.ndarray, intrinsics: np.ndarray, width: int, height: int) -> Frame:
        """c2w (4, 4) OpenCV camera-to-world, intrinsics (3, 3) -> Frame of size (height, width)."""
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pixels = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
        directions = (pixels @ np.linalg.inv(intrinsics).T) @ c2w[:3, :3].T
        origins = np.broadcast_to(c2w[:3, 3], directions.shape)
        face, t = self.caster.first_hit(origins, directions)
        hit = face >= 0

        depth = np.where(hit, t, 0.0)
        semantic = np.full(u.size, -1, dtype=np.int64)
        instance = np.zeros(u.size, dtype=np.int64)
        semantic[hit] = self.scene.face_semantic[face[hit]]
        instance[hit] = self.scene.face_instance[face[hit]]
        rgb = np.zeros((u.size, 3))
        rgb[hit] = self._shade(origins[hit] + t[hit, None] * directions[hit], directions[hit], face[hit])
        rgb8 = np.round(np.clip(rgb, 0.0, 1.0) ** (1 / 2.2) * 255).astype(np.uint8)
        return Frame(
            rgb=rgb8.reshape(height, width, 3),
            depth=depth.reshape(height, width).astype(np.float32),
            semantic=semantic.reshape(height, width),
            instance=instance.reshape(height, width),
        )

    def render_many(
        self, c2w: np.ndarray, intrinsics: np.ndarray, width: int, height: int, threads: int | None = None
    ) -> list[Frame]:
        """c2w (F, 4, 4), intrinsics (F, 3, 3) -> F frames, `threads` at a time (None: one per usable
        CPU, at most 4). Frames are independent and numpy / embree release the GIL in the heavy
        parts, so threads scale on idle cores; the frames are the same for any `threads`."""
        frames = len(c2w)
        if threads is None:
            usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
            threads = min(4, usable or 1)
        threads = max(1, min(int(threads), frames))
        if threads == 1:
            return [self.render(c2w[i], intrinsics[i], width, height) for i in range(frames)]
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(lambda i: self.render(c2w[i], intrinsics[i], width, height), range(frames)))

    def _shade(self, points: np.ndarray, directions: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Linear RGB radiance of hit points (M, 3) seen along directions (M, 3). Only the first
        (main) light casts shadows; the others act as soft fill lights."""
        normals = self.face_normals[face]
        facing = np.einsum("ij,ij->i", normals, directions) > 0
        normals[facing] *= -1.0  # two-sided surfaces: the normal faces the camera
        base = albedo(points, self.scene.face_material[face], self.scene.materials)
        light_sum = np.full((len(points), 3), self.scene.ambient, dtype=np.float32)
        points32 = points.astype(np.float32)
        for light_index, light in enumerate(self.scene.lights):
            to_light = light.position.astype(np.float32) - points32
            distance = np.sqrt(np.einsum("ij,ij->i", to_light, to_light))
            to_light /= distance[:, None]
            lambert = np.clip(np.einsum("ij,ij->i", normals, to_light), 0.0, None) / (
                1.0 + (distance / 3.0) ** 2
            )
            if self.shadows and light_index == 0:
                lit = np.flatnonzero(lambert > 0)
                origin = points32[lit] + normals[lit] * 1e-4
                blocked = self.caster.occluded(origin, to_light[lit], distance[lit] - 1e-3)
                lambert[lit[blocked]] = 0.0
            light_sum += lambert[:, None] * light.color.astype(np.float32)
        return base * light_sum * np.float32(self.exposure)
