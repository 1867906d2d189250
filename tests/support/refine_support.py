"""Predictions with known cameras for the refinement tests: a procedural scene's exact depth and
labels, lifted by cameras perturbed by a seeded rotation and focal error (a model whose depth is
right and whose cameras are off)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pano3d.data.synth.classes import CLASS_NAMES, THING_CLASSES
from pano3d.data.synth.generate import SceneData, generate_scene
from pano3d.prediction import Prediction, Segment


def lift(depth: np.ndarray, intrinsics: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N, H, W) depth, (N, 3, 3) K, (N, 4, 4) c2w -> (N, H, W, 3) world points."""
    num, height, width = depth.shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    out = np.zeros((num, height, width, 3))
    for i in range(num):
        K = intrinsics[i]
        cam = (
            np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            * depth[i][..., None]
        )
        out[i] = cam @ poses[i, :3, :3].T + poses[i, :3, 3]
    return out


def perturbed_cameras(scene: SceneData, degrees: tuple[float, float], focal_factor: float, seed: int):
    """(intrinsics, c2w poses): every frame but the first rotated about its centre by a random axis and
    an angle drawn in `degrees`, every focal multiplied by `focal_factor`."""
    rng = np.random.default_rng(seed)
    K = scene.intrinsics.astype(np.float64).copy()
    K[:, 0, 0] *= focal_factor
    K[:, 1, 1] *= focal_factor
    poses = scene.camera_poses.astype(np.float64).copy()
    for i in range(1, len(poses)):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.deg2rad(rng.uniform(*degrees))
        poses[i, :3, :3] = poses[i, :3, :3] @ Rotation.from_rotvec(axis * angle).as_matrix()
    return K, poses


def identity_cameras(scene: SceneData, focal_factor: float):
    """(intrinsics, c2w poses) of a model whose cameras are far off in the way the shipped model's
    are (issue 27): every rotation the identity, centres kept, every focal times `focal_factor`."""
    K = scene.intrinsics.astype(np.float64).copy()
    K[:, :2, :2] *= focal_factor
    poses = scene.camera_poses.astype(np.float64).copy()
    poses[:, :3, :3] = np.eye(3)
    return K, poses


def scene_prediction(scene: SceneData, intrinsics: np.ndarray, poses: np.ndarray) -> Prediction:
    """A `Prediction` of the scene's exact depth and labels on the given cameras."""
    depth = scene.depth.astype(np.float64)
    points = lift(depth, intrinsics, poses)
    confidence = np.where(depth > 0, 5.0, 0.0).astype(np.float32)
    instance = np.zeros(scene.instance.shape, np.int32)
    segments = []
    for k, scene_id in enumerate(np.unique(scene.instance[scene.instance > 0]), start=1):
        instance[scene.instance == scene_id] = k
        cls = scene.instance_classes[int(scene_id)]
        segments.append(Segment(k, cls, CLASS_NAMES[cls], True, 0.9, [k - 1]))
    return Prediction(
        images=scene.images,
        points=points.astype(np.float32),
        confidence=confidence,
        camera_poses=poses.astype(np.float32),
        intrinsics=intrinsics.astype(np.float32),
        semantic=scene.semantic.astype(np.int32),
        instance=instance,
        segments=segments,
        class_names=list(CLASS_NAMES),
        is_thing=np.asarray(THING_CLASSES, bool),
        frame_names=[f"{i:06d}" for i in range(len(scene.images))],
        depth=depth.astype(np.float32),
    )


def relative_rotation_errors(
    poses: np.ndarray, truth: np.ndarray, frames: np.ndarray | None = None
) -> np.ndarray:
    """Degrees between predicted and true relative rotations of every frame pair (of `frames`)."""
    frames = np.arange(len(poses)) if frames is None else np.asarray(frames)
    out = []
    for a in range(len(frames)):
        for b in range(a + 1, len(frames)):
            i, j = frames[a], frames[b]
            r = poses[i, :3, :3].T @ poses[j, :3, :3]
            g = truth[i, :3, :3].T @ truth[j, :3, :3]
            cos = (np.trace(r.T @ g) - 1.0) / 2.0
            out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.asarray(out)


# the generator version the numbers of docs/refine.md were measured on
SCENE_VERSION = "pano3d-synth-1"


def make_scene(seed: int = 3, frames: int = 8, size: tuple[int, int] = (224, 168)) -> SceneData:
    return generate_scene(seed, frames=frames, size=size, threads=1, version=SCENE_VERSION)
