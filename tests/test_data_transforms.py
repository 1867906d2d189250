"""Resize / crop keep the geometry (unprojected 3D points) and colour jitter is seeded."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pano3d.data.sample import check_sample, sample_from_scene
from pano3d.data.sampler import sampler_rng
from pano3d.data.synth.generate import generate_scene
from pano3d.data.transforms import (
    ColorJitterConfig,
    TransformConfig,
    apply_transforms,
    color_jitter,
    fit_box,
    hflip_sample,
    resize_crop,
)


@pytest.fixture(scope="module")
def sample():
    return sample_from_scene(generate_scene(seed=4, frames=2, size=(96, 72)))


def camera_points(depth: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """depth (H, W), K (3, 3) -> camera-frame points (H, W, 3), pixel centres at integer coordinates."""
    v, u = torch.meshgrid(torch.arange(depth.shape[0]), torch.arange(depth.shape[1]), indexing="ij")
    k = k.double()
    d = depth.double()
    return torch.stack([(u - k[0, 2]) / k[0, 0] * d, (v - k[1, 2]) / k[1, 1] * d, d], dim=-1)


def test_crop_then_downscale_by_three_keeps_the_same_3d_points(sample):
    # resize 96x72 -> 32x24 (factor 1/3: output pixel centres land exactly on input pixel centres),
    # then crop 20x16 at (5, 4): output pixel (u, v) is input pixel (3 (u + 5) + 1, 3 (v + 4) + 1)
    out = resize_crop(sample, (32, 24), (5, 4, 20, 16))
    check_sample(out)
    for f in range(2):
        before = camera_points(sample["depth"][f], sample["intrinsics"][f])
        after = camera_points(out["depth"][f], out["intrinsics"][f])
        rows = 3 * (torch.arange(16) + 4) + 1
        cols = 3 * (torch.arange(20) + 5) + 1
        expected = before[rows][:, cols]
        assert torch.allclose(after, expected, rtol=1e-5, atol=1e-6)
        assert torch.equal(out["semantic"][f], sample["semantic"][f][rows][:, cols])
        assert torch.equal(out["instance"][f], sample["instance"][f][rows][:, cols])


@pytest.mark.parametrize("resized, box", [((130, 97), (7, 3, 112, 84)), ((50, 38), (0, 0, 50, 38)),
                                          ((96, 72), (10, 20, 60, 40))])  # fmt: skip
def test_any_resize_crop_keeps_points_within_the_sampled_pixel(sample, resized, box):
    """Each output point, projected back into the input camera, lands in the input pixel whose depth it
    carries, so its 3D position is within that pixel's footprint."""
    out = resize_crop(sample, resized, box)
    k_in = sample["intrinsics"][0].double()
    points = camera_points(out["depth"][0], out["intrinsics"][0]).reshape(-1, 3)
    u = points[:, 0] / points[:, 2] * k_in[0, 0] + k_in[0, 2]
    v = points[:, 1] / points[:, 2] * k_in[1, 1] + k_in[1, 2]
    source_u, source_v = torch.floor(u + 0.5).long(), torch.floor(v + 0.5).long()
    assert (source_u >= 0).all() and (source_u < 96).all() and (source_v >= 0).all() and (source_v < 72).all()
    matches = torch.isclose(sample["depth"][0][source_v, source_u], out["depth"][0].reshape(-1).float())
    tie = ((u - source_u).abs() > 0.499) | ((v - source_v).abs() > 0.499)  # on a pixel border (float32 K)
    assert (matches | tie).all() and matches.float().mean() > 0.9
    scale = resized[0] / 96
    if scale >= 1:  # upsampling: the back-projection is within half an input pixel of its centre
        assert (u - source_u).abs().max() <= 0.5 + 1e-6 and (v - source_v).abs().max() <= 0.5 + 1e-6


def test_wrong_intrinsics_update_would_be_caught(sample):
    out = resize_crop(sample, (32, 24), (5, 4, 20, 16))
    out["intrinsics"][0, 0, 2] += 0.5  # a classic half-pixel mistake
    before = camera_points(sample["depth"][0], sample["intrinsics"][0])
    after = camera_points(out["depth"][0], out["intrinsics"][0])
    expected = before[3 * (torch.arange(16) + 4) + 1][:, 3 * (torch.arange(20) + 5) + 1]
    assert not torch.allclose(after, expected, rtol=1e-5, atol=1e-6)


def test_fit_box_covers_the_output():
    rng = np.random.default_rng(0)
    resized, box = fit_box((640, 480), (224, 224), "center", rng)
    assert resized == (299, 224) and box == (37, 0, 224, 224)
    for _ in range(20):
        resized, (x0, y0, w, h) = fit_box((640, 480), (112, 64), "random", rng)
        assert (w, h) == (112, 64) and x0 + w <= resized[0] and y0 + h <= resized[1]


def test_color_jitter_is_seeded_bounded_and_changes_colours(sample):
    cfg = ColorJitterConfig(brightness=0.4, contrast=0.4, saturation=0.4)
    a = color_jitter(sample["images"], cfg, sampler_rng(0, 1, 2))
    b = color_jitter(sample["images"], cfg, sampler_rng(0, 1, 2))
    c = color_jitter(sample["images"], cfg, sampler_rng(0, 1, 3))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.min() >= 0 and a.max() <= 1 and a.shape == sample["images"].shape
    identity = color_jitter(sample["images"], ColorJitterConfig(0, 0, 0), sampler_rng(0, 0, 0))
    assert torch.allclose(identity, sample["images"], atol=1e-6)


def test_jitter_per_sequence_or_per_frame(sample):
    images = sample["images"][:1].repeat(2, 1, 1, 1)
    same = color_jitter(images, ColorJitterConfig(per_frame=False), sampler_rng(0, 0, 0))
    different = color_jitter(images, ColorJitterConfig(per_frame=True), sampler_rng(0, 0, 0))
    assert torch.equal(same[0], same[1]) and not torch.equal(different[0], different[1])


def test_apply_transforms_resizes_and_is_deterministic(sample):
    cfg = TransformConfig(size=(48, 40), crop="random")
    a, b = apply_transforms(sample, cfg, 0, 5), apply_transforms(sample, cfg, 0, 5)
    check_sample(a)
    assert a["images"].shape == (2, 3, 40, 48)
    assert all(torch.equal(a[k], b[k]) for k in ("images", "depth", "intrinsics"))


def _world_points(depth: torch.Tensor, k: torch.Tensor, c2w: torch.Tensor) -> torch.Tensor:
    local = camera_points(depth, k).reshape(-1, 3)
    c2w = c2w.double()
    return local @ c2w[:3, :3].T + c2w[:3, 3]


def test_hflip_mirrors_the_world_consistently_across_frames(sample):
    out = hflip_sample(sample)
    check_sample(out)
    mirror = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    for f in range(2):
        assert torch.equal(out["images"][f], sample["images"][f].flip(-1))
        assert torch.equal(out["semantic"][f], sample["semantic"][f].flip(-1))
        before = _world_points(sample["depth"][f], sample["intrinsics"][f], sample["camera_poses"][f])
        after = _world_points(out["depth"][f], out["intrinsics"][f], out["camera_poses"][f])
        width = sample["depth"].shape[-1]
        before = before.reshape(-1, width, 3).flip(1).reshape(-1, 3)  # pixel u -> W - 1 - u
        assert torch.allclose(after, before * mirror, atol=1e-4)
        rotation = out["camera_poses"][f][:3, :3].double()
        assert torch.det(rotation) == pytest.approx(1.0, abs=1e-5)


def test_zoom_and_flip_are_seeded(sample):
    cfg = TransformConfig(size=(48, 36), crop="random", jitter=None, zoom=(1.0, 1.5), hflip=0.5)
    draws = [apply_transforms(sample, cfg, epoch=0, index=i) for i in range(6)]
    again = [apply_transforms(sample, cfg, epoch=0, index=i) for i in range(6)]
    assert all(torch.equal(a["images"], b["images"]) for a, b in zip(draws, again))
    assert all(d["images"].shape[-2:] == (36, 48) for d in draws)
    focal = {round(float(d["intrinsics"][0, 0, 0]), 3) for d in draws}
    assert len(focal) > 1  # the zoom changes the focal length
    plain = apply_transforms(sample, TransformConfig(size=(48, 36), crop="random", jitter=None), 0, 3)
    legacy = apply_transforms(sample, TransformConfig(size=(48, 36), crop="random", jitter=None), 0, 3)
    assert torch.equal(plain["images"], legacy["images"])
