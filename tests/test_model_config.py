"""Presets: shapes for every preset (paper sizes on the meta device), parameter budgets."""

from __future__ import annotations

import pytest
import torch

from pano3d.errors import UserError
from pano3d.model import PRESET_NAMES, Pano3D, pano3d_preset


def online_backbone_available() -> bool:
    try:
        from pano3d.backbones.online import OnlineBackbone  # noqa: F401
    except ImportError:
        return False
    return True


def needs_backbone(name: str):
    kind = pano3d_preset(name).backbone
    if kind == "online" and not online_backbone_available():
        pytest.skip("pano3d.backbones.online.OnlineBackbone is not available yet")


def test_every_preset_validates_and_unknown_names_are_listed():
    for name in PRESET_NAMES:
        pano3d_preset(name).validate()
    with pytest.raises(UserError, match="paper_pi3"):
        pano3d_preset("huge")


def test_presets_are_fresh_copies():
    a = pano3d_preset("tiny")
    a.head.class_names.append("x")
    a.backbone_config["dec_depth"] = 99
    b = pano3d_preset("tiny")
    assert b.head.class_names == [] and b.backbone_config["dec_depth"] != 99


@pytest.mark.parametrize(
    "name, grid, queries",
    [("paper_must3r", (24, 32), 100), ("paper_pi3", (27, 37), 200), ("small", (14, 14), 50),
     ("small_all_to_all", (16, 16), 50)],
)  # fmt: skip
def test_large_presets_on_the_meta_device(name, grid, queries):
    needs_backbone(name)
    config = pano3d_preset(name)
    with torch.device("meta"):
        model = Pano3D(config)
        enc_dim, dec_dim = config.feature_dims()
        seg = model.head(torch.empty(1, 2, *grid, enc_dim), torch.empty(1, 2, *grid, dec_dim))
    head = config.head
    assert seg.class_logits.shape == (1, queries, head.num_classes + 1)
    assert seg.mask_logits.shape == (1, queries, 2, 4 * grid[0], 4 * grid[1])
    assert len(seg.aux) == head.num_layers
    if name.startswith("paper"):
        assert head.num_layers == 9 and head.hidden_dim == 256 and head.mask_dim == 256


@pytest.mark.parametrize("name", ["tiny", "tiny_all_to_all"])
def test_tiny_presets_have_under_two_million_parameters(name):
    needs_backbone(name)
    model = Pano3D(pano3d_preset(name))
    assert sum(p.numel() for p in model.parameters()) < 2_000_000


def test_real_tiny_all_to_all_forward_and_frame_permutation():
    # float32: the Pi3 heads always run in fp32, as in the official code
    model = Pano3D(pano3d_preset("tiny_all_to_all")).eval()
    images = torch.rand(1, 3, 3, 28, 42)
    perm = torch.tensor([2, 0, 1])
    with torch.no_grad():
        out = model.forward_all(images)
        out_perm = model.forward_all(images[:, perm])
    seg = out.segmentation
    assert seg.mask_logits.shape == (1, 8, 3, 8, 12)  # 4x the 2x3 grid of 14-px patches
    assert out.geometry.points.shape == (1, 3, 28, 42, 3)
    torch.testing.assert_close(
        out_perm.segmentation.mask_logits, seg.mask_logits[:, :, perm], rtol=1e-4, atol=1e-4
    )
    torch.testing.assert_close(out_perm.segmentation.class_logits, seg.class_logits, rtol=1e-4, atol=1e-4)
    assert seg.mask_logits.std() > 1e-3  # not trivially constant


def test_real_tiny_online_update_render():
    needs_backbone("tiny")
    model = Pano3D(pano3d_preset("tiny")).eval()
    with torch.no_grad():
        memory, keyframes = model.update(torch.rand(1, 2, 3, 32, 48))
        out = model.render(torch.rand(1, 3, 3, 32, 48), memory, keyframes.segmentation.queries)
    assert out.segmentation.mask_logits.shape == (1, 8, 3, 8, 12)
    assert out.geometry.points.shape == (1, 3, 32, 48, 3)


def test_real_tiny_online_cameras_on_request():
    needs_backbone("tiny")
    model = Pano3D(pano3d_preset("tiny")).eval()
    with torch.no_grad():
        memory, keyframes = model.update(torch.rand(1, 2, 3, 32, 32), compute_cameras=True)
    assert keyframes.geometry.camera_poses.shape == (1, 2, 4, 4)


def test_real_tiny_online_render_depends_on_the_carried_queries():
    needs_backbone("tiny")
    model = Pano3D(pano3d_preset("tiny")).eval()
    frames = torch.rand(1, 2, 3, 32, 32)
    with torch.no_grad():
        memory, keyframes = model.update(frames)
        carried = keyframes.segmentation.queries
        out = model.render(frames, memory, carried)
        moved = model.render(frames, memory, carried + torch.randn_like(carried))
    assert not torch.allclose(out.segmentation.mask_logits, moved.segmentation.mask_logits)
    assert torch.equal(out.geometry.points, moved.geometry.points)
