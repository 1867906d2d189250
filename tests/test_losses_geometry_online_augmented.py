"""The online loss's GT after every training augmentation (issue 27): on a rendered scene, through
`apply_transforms` and `collate` as training reads it, the GT global pointmap of view j is
pose_0^-1 pose_j local_j (reference = view 0), it lands on the reference view's own depth where
both see the same surface, and the camera fit of `pano3d predict` recovers the GT relative poses
from the GT pointmaps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pano3d.data.sample import collate, sample_from_scene
from pano3d.data.synth.generate import generate_scene
from pano3d.data.transforms import TransformConfig, apply_transforms
from pano3d.geometry.transforms import depth_to_local_points, points_in_view_frame, se3_inverse
from pano3d.inference.chunks import cameras_from_geometry
from pano3d.losses.config import OnlineGeometryConfig
from pano3d.losses.geometry_online import online_geometry_loss

AUGMENTATIONS = {
    "none": TransformConfig(size=None, jitter=None),
    "resize": TransformConfig(size=(64, 48), jitter=None),
    "random_crop_zoom": TransformConfig(size=(64, 48), crop="random", zoom=(1.2, 1.35), jitter=None),
    "hflip": TransformConfig(size=None, jitter=None, hflip=1.0),
    "all": TransformConfig(size=(64, 48), crop="random", zoom=(1.2, 1.35), hflip=1.0),
}


@pytest.fixture(scope="module")
def scene_sample():
    scene = generate_scene(seed=3, frames=16, size=(80, 60), threads=1)
    return sample_from_scene(scene, [4, 5, 6])


def _batch(sample, name):
    return collate([apply_transforms(sample, AUGMENTATIONS[name], epoch=0, index=7)])


def _expected_global(batch) -> torch.Tensor:
    """pose_0^-1 pose_j local_j in float64, written out: (N, H, W, 3)."""
    depth, k, poses = batch["depth"][0].double(), batch["intrinsics"][0].double(), batch["camera_poses"][0]
    height, width = depth.shape[-2:]
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")  # fmt: skip
    out = []
    for j in range(depth.shape[0]):
        x = (u - k[j, 0, 2] - k[j, 0, 1] * (v - k[j, 1, 2]) / k[j, 1, 1]) / k[j, 0, 0] * depth[j]
        y = (v - k[j, 1, 2]) / k[j, 1, 1] * depth[j]
        local = torch.stack([x, y, depth[j]], dim=-1)
        relative = torch.linalg.inv(poses[0].double()) @ poses[j].double()
        out.append(local @ relative[:3, :3].T + relative[:3, 3])
    return torch.stack(out)


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
def test_gt_global_is_the_reference_frame_pointmap_after_every_augmentation(scene_sample, name):
    batch = _batch(scene_sample, name)
    expected = _expected_global(batch)
    # the loss's own GT, and the loss of a prediction equal to the expected GT: only the regulariser
    local = depth_to_local_points(batch["depth"], batch["intrinsics"])
    gt_global = points_in_view_frame(local, batch["camera_poses"])[0].double()
    assert torch.allclose(gt_global, expected, atol=1e-4)
    conf = torch.full(batch["depth"].shape, 2.0)
    cfg = OnlineGeometryConfig(alpha=0.2)
    losses = online_geometry_loss(expected[None].float(), local.float(), conf, batch["depth"],
                                  batch["intrinsics"], batch["camera_poses"], config=cfg)  # fmt: skip
    assert float(losses["loss_global"]) == pytest.approx(-0.2 * math.log(2.0), abs=1e-4)
    assert float(losses["loss_local"]) == pytest.approx(-0.2 * math.log(2.0), abs=1e-4)


def _landing_on_reference(batch) -> float:
    """Share of view 1's pixels whose GT global point projects into view 0 in front of it and
    lands within 5 % of view 0's depth there (among the pixels that project inside view 0)."""
    depth, k = batch["depth"][0], batch["intrinsics"][0].double()
    gt_global = points_in_view_frame(depth_to_local_points(depth[None], batch["intrinsics"]),
                                     batch["camera_poses"])[0].double()  # fmt: skip
    points = gt_global[1][depth[1] > 0]
    pixels = points @ k[0].T
    z = pixels[:, 2]
    col, row = (pixels[:, 0] / z).round().long(), (pixels[:, 1] / z).round().long()
    height, width = depth.shape[-2:]
    inside = (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    observed = depth[0][row[inside], col[inside]].double()
    return float(((z[inside] - observed).abs() <= 0.05 * observed).double().mean())


@pytest.mark.parametrize("name", [n for n in AUGMENTATIONS if n != "none"])
def test_views_still_agree_in_the_reference_frame_after_augmentation(scene_sample, name):
    before = _landing_on_reference(_batch(scene_sample, "none"))
    assert before > 0.6  # the fixture's views overlap
    assert _landing_on_reference(_batch(scene_sample, name)) > before - 0.1


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
def test_camera_fit_recovers_gt_relative_poses_from_gt_pointmaps(scene_sample, name):
    batch = _batch(scene_sample, name)
    local = depth_to_local_points(batch["depth"], batch["intrinsics"])[0]
    gt_global = points_in_view_frame(local[None], batch["camera_poses"])[0]
    valid = batch["depth"][0] > 0
    local = torch.where(valid[..., None], local, torch.nan)
    gt_global = torch.where(valid[..., None], gt_global, torch.nan)
    _, poses = cameras_from_geometry(local, gt_global, torch.full(valid.shape, 2.0))
    c2w = batch["camera_poses"][0].double()
    relative = (se3_inverse(c2w[:1]) @ c2w).numpy()
    for j in range(len(relative)):
        assert _angle_deg(poses[j].double().numpy(), relative[j]) < 0.1
        assert np.allclose(poses[j, :3, 3].double().numpy(), relative[j, :3, 3], atol=1e-3)
