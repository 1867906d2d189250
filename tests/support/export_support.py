"""A small synthetic `Prediction` with known geometry and labels, shared by the export tests."""

from __future__ import annotations

import numpy as np

from pano3d.prediction import Prediction, Segment

HEIGHT, WIDTH, FRAMES = 32, 40, 3
CLASS_NAMES = ["floor", "chair", "table"]
IS_THING = np.array([False, True, True])
LOW_CONF_BLOCK = 4  # the top-left LOW_CONF_BLOCK^2 pixels of each frame have confidence 1.0


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def camera_poses() -> np.ndarray:
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    for i in range(FRAMES):
        angle = 0.15 * i
        poses[i, :3, :3] = rotation_y(angle) @ np.array(
            [[1, 0, 0], [0, np.cos(0.1 * i), -np.sin(0.1 * i)], [0, np.sin(0.1 * i), np.cos(0.1 * i)]]
        )
        poses[i, :3, 3] = [0.3 * i, -0.05 * i, 0.1 * i]
    return poses


def intrinsics() -> np.ndarray:
    K = np.array([[40.0, 0, WIDTH / 2], [0, 42.0, HEIGHT / 2], [0, 0, 1]])
    return np.tile(K, (FRAMES, 1, 1))


def label_maps() -> tuple[np.ndarray, np.ndarray]:
    """semantic (N, H, W) and instance (N, H, W): floor = segment 1 (every frame), chair = 2
    (frames 0, 1), table = 3 (frames 1, 2); a few unlabelled pixels (-1 / 0)."""
    semantic = np.full((FRAMES, HEIGHT, WIDTH), -1, np.int32)
    instance = np.zeros((FRAMES, HEIGHT, WIDTH), np.int32)
    semantic[:, 20:] = 0
    instance[:, 20:] = 1
    for frame in (0, 1):
        semantic[frame, 6:18, 8:18] = 1
        instance[frame, 6:18, 8:18] = 2
    for frame in (1, 2):
        semantic[frame, 4:16, 24:36] = 2
        instance[frame, 4:16, 24:36] = 3
    return semantic, instance


def make_prediction(class_names: list[str] | None = None, frame_names: list[str] | None = None) -> Prediction:
    rng = np.random.default_rng(0)
    poses, K = camera_poses(), intrinsics()
    v, u = np.meshgrid(np.arange(HEIGHT), np.arange(WIDTH), indexing="ij")
    points = np.empty((FRAMES, HEIGHT, WIDTH, 3), np.float32)
    for i in range(FRAMES):
        depth = 2.0 + 0.02 * u + 0.01 * v + 0.1 * i
        rays = np.stack([(u - K[i, 0, 2]) / K[i, 0, 0], (v - K[i, 1, 2]) / K[i, 1, 1], np.ones_like(u)], -1)
        cam = rays * depth[..., None]
        points[i] = cam @ poses[i, :3, :3].T + poses[i, :3, 3]
    confidence = np.full((FRAMES, HEIGHT, WIDTH), 3.0, np.float32)
    confidence[:, :LOW_CONF_BLOCK, :LOW_CONF_BLOCK] = 1.0
    confidence += rng.uniform(0, 0.5, confidence.shape).astype(np.float32)
    images = rng.integers(0, 256, (FRAMES, HEIGHT, WIDTH, 3), dtype=np.uint8)
    semantic, instance = label_maps()
    names = class_names or CLASS_NAMES
    segments = [
        Segment(1, 0, names[0], False, 0.9, [3], pixel_count=int((instance == 1).sum())),
        Segment(2, 1, names[1], True, 0.8, [0], pixel_count=int((instance == 2).sum())),
        Segment(3, 2, names[2], True, 0.7, [1], pixel_count=int((instance == 3).sum())),
    ]
    # query k predicts segment query_segment[k] at mask resolution (H/4, W/4); query 2 predicts nothing
    query_segment = [2, 3, 0, 1]
    low = instance[:, 2::4, 2::4]
    mask_logits = np.stack([np.where(low == s, 8.0, -8.0) for s in query_segment]).astype(np.float16)
    embeddings = rng.normal(size=(4, 8)).astype(np.float32)
    class_logits = rng.normal(size=(4, len(names) + 1)).astype(np.float32)
    return Prediction(
        images=images,
        points=points,
        confidence=confidence,
        camera_poses=poses.astype(np.float32),
        intrinsics=K.astype(np.float32),
        semantic=semantic,
        instance=instance,
        segments=segments,
        class_names=list(names),
        is_thing=IS_THING.copy(),
        frame_names=frame_names or [f"frame_{i:03d}.jpg" for i in range(FRAMES)],
        query_embeddings=embeddings,
        query_mask_logits=mask_logits,
        query_scores=np.array([0.8, 0.7, 0.0, 0.9], np.float32),
        query_class_logits=class_logits,
        logit_scale=10.0,
        notes=["synthetic"],
    )
