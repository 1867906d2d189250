"""The sample dict: what every scene reader (synthetic, ScanNet, ScanNet++) returns for a sequence.

Keys (N frames of H x W pixels):
    images        float32 (N, 3, H, W) RGB in [0, 1]
    depth         float32 (N, H, W) z-depth along the optical axis in metres, 0 = invalid
    intrinsics    float32 (N, 3, 3) pinhole K of each frame, pixel centres at integer coordinates
    camera_poses  float32 (N, 4, 4) camera-to-world, OpenCV axes (x right, y down, z forward)
    semantic      int64 (N, H, W) index into `class_names`, -1 = ignore / unlabelled
    instance      int64 (N, H, W) scene-level instance id, 0 = none (stuff or void), same id in every frame
    class_names   list[str] the dataset's class list (usable as text prompts)
    thing_classes list[bool] per class: True = countable thing, False = stuff
    scene         str scene name
    frame_ids     list[int] frame indices within the scene, in sequence order
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

SAMPLE_KEYS = (
    "images", "depth", "intrinsics", "camera_poses", "semantic", "instance",
    "class_names", "thing_classes", "scene", "frame_ids",
)  # fmt: skip


def make_sample(
    images: np.ndarray,
    depth: np.ndarray,
    intrinsics: np.ndarray,
    camera_poses: np.ndarray,
    semantic: np.ndarray,
    instance: np.ndarray,
    class_names: Sequence[str],
    thing_classes: Sequence[bool],
    scene: str,
    frame_ids: Sequence[int],
) -> dict:
    """Build a checked sample dict from numpy arrays.

    images (N, H, W, 3) uint8 (or float in [0, 1]); depth (N, H, W) metres; intrinsics (N, 3, 3);
    camera_poses (N, 4, 4); semantic / instance (N, H, W) integers.
    """
    images = np.asarray(images)
    if images.dtype == np.uint8:
        images_f = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))).float().div_(255.0)
    else:
        images_f = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2), dtype=np.float32))
    sample = {
        "images": images_f,
        "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)),
        "intrinsics": torch.from_numpy(np.ascontiguousarray(intrinsics, dtype=np.float32)),
        "camera_poses": torch.from_numpy(np.ascontiguousarray(camera_poses, dtype=np.float32)),
        "semantic": torch.from_numpy(np.ascontiguousarray(semantic, dtype=np.int64)),
        "instance": torch.from_numpy(np.ascontiguousarray(instance, dtype=np.int64)),
        "class_names": [str(c) for c in class_names],
        "thing_classes": [bool(t) for t in thing_classes],
        "scene": str(scene),
        "frame_ids": [int(i) for i in frame_ids],
    }
    check_sample(sample)
    return sample


def check_sample(sample: dict) -> None:
    """Raise ValueError naming the key if `sample` does not follow the sample-dict contract."""
    missing = [k for k in SAMPLE_KEYS if k not in sample]
    if missing:
        raise ValueError(f"sample dict misses keys {missing}")
    images = sample["images"]
    if images.dtype != torch.float32 or images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"'images' must be float32 (N, 3, H, W), got {images.dtype} {tuple(images.shape)}")
    n, _, h, w = images.shape
    expected = {
        "depth": (torch.float32, (n, h, w)),
        "intrinsics": (torch.float32, (n, 3, 3)),
        "camera_poses": (torch.float32, (n, 4, 4)),
        "semantic": (torch.int64, (n, h, w)),
        "instance": (torch.int64, (n, h, w)),
    }
    for key, (dtype, shape) in expected.items():
        value = sample[key]
        if value.dtype != dtype or tuple(value.shape) != shape:
            raise ValueError(f"'{key}' must be {dtype} {shape}, got {value.dtype} {tuple(value.shape)}")
    if len(sample["class_names"]) != len(sample["thing_classes"]):
        raise ValueError("'class_names' and 'thing_classes' must have the same length")
    if len(sample["frame_ids"]) != n:
        raise ValueError(f"'frame_ids' has {len(sample['frame_ids'])} entries for {n} frames")
    semantic = sample["semantic"]
    if semantic.numel() and (semantic.min() < -1 or semantic.max() >= len(sample["class_names"])):
        raise ValueError("'semantic' holds ids outside [-1, len(class_names))")


def sample_from_scene(scene, frame_ids: Sequence[int] | None = None) -> dict:
    """Sample dict straight from an in-memory `SceneData` (no disk), e.g. for the demo."""
    ids = list(range(len(scene.images))) if frame_ids is None else [int(i) for i in frame_ids]
    return make_sample(
        scene.images[ids], scene.depth[ids], scene.intrinsics[ids], scene.camera_poses[ids],
        scene.semantic[ids], scene.instance[ids], scene.class_names, scene.thing_classes, scene.name, ids,
    )  # fmt: skip


def collate(samples: Sequence[dict]) -> dict:
    """Batch equal-size sequences: tensors stacked to a leading B, everything else kept as a list."""
    if not samples:
        raise ValueError("collate got an empty list of samples")
    batch = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        if isinstance(values[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) > 1:
                raise ValueError(
                    f"collate: '{key}' has different shapes {sorted(shapes)}; use the same number of frames "
                    "and image size for every sequence of a batch (set the transform's size)"
                )
            batch[key] = torch.stack(values)
        else:
            batch[key] = values
    return batch
