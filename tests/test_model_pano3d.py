"""The Pano3D model on a tiny fake backbone (both kinds) and on the real tiny all-to-all backbone."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from pano3d.backbones.base import EncoderOutput, GeometryOutput
from pano3d.errors import UserError
from pano3d.heads import HeadConfig
from pano3d.model import Pano3D, Pano3DConfig, pano3d_preset

PATCH = 8


class FakeBackbone(nn.Module):
    """A linear 'encoder' per patch, a linear 'decoder' mixing each frame with the mean of its context.

    Online: the context is the memory (update: memory + the new frames; render: memory only).
    All-to-all: the context is all frames.
    """

    def __init__(self, enc_dim: int, dec_dim: int) -> None:
        super().__init__()
        self.encoder = nn.Linear(3 * PATCH * PATCH, enc_dim)
        self.decoder = nn.Linear(enc_dim, dec_dim)
        self.point_head = nn.Linear(dec_dim, 4 * PATCH * PATCH)

    def encode(self, images: torch.Tensor) -> EncoderOutput:
        B, N, _, H, W = images.shape
        h, w = H // PATCH, W // PATCH
        patches = images.reshape(B, N, 3, h, PATCH, w, PATCH).permute(0, 1, 3, 5, 2, 4, 6)
        tokens = self.encoder(patches.reshape(B, N, h * w, -1))
        pos = torch.zeros(B, N, h * w, 2, dtype=torch.long)
        return EncoderOutput(tokens, pos, (h, w), (H, W))

    def _geometry(self, enc: EncoderOutput, context: torch.Tensor) -> GeometryOutput:
        B, N, T, _ = enc.tokens.shape
        (h, w), (H, W) = enc.grid, enc.image_size
        dec = self.decoder(enc.tokens + context.mean(dim=(1, 2))[:, None, None])
        raw = self.point_head(dec).reshape(B, N, h, w, 4, PATCH, PATCH).permute(0, 1, 2, 5, 3, 6, 4)
        raw = raw.reshape(B, N, H, W, 4)
        return GeometryOutput(
            points=raw[..., :3], local_points=raw[..., :3], conf=1 + raw[..., 3].exp(), camera_poses=None,
            enc_features=enc.tokens.reshape(B, N, h, w, -1), dec_features=dec.reshape(B, N, h, w, -1),
        )  # fmt: skip

    def forward(self, images: torch.Tensor) -> GeometryOutput:
        enc = self.encode(images)
        return self._geometry(enc, enc.tokens)

    def update(self, enc: EncoderOutput, memory: torch.Tensor | None = None):
        memory = enc.tokens if memory is None else torch.cat((memory, enc.tokens), dim=1)
        return memory, self._geometry(enc, memory)

    def render(self, enc: EncoderOutput, memory: torch.Tensor) -> GeometryOutput:
        return self._geometry(enc, memory)


def fake_model(preset: str = "tiny", **head_changes) -> Pano3D:
    config = pano3d_preset(preset)
    config.head = dataclasses.replace(config.head, **head_changes)
    return Pano3D(config, backbone=FakeBackbone(*config.feature_dims()))


def images(N=3, H=16, W=24, B=1):
    return torch.rand(B, N, 3, H, W)


def test_online_update_then_render_shapes():
    model = fake_model("tiny")
    memory, out_kf = model.update(images(N=2))
    out = model.render(images(N=3), memory, out_kf.segmentation.queries)
    K, C = model.config.head.num_queries, model.config.head.num_classes
    seg = out.segmentation
    assert seg.class_logits.shape == (1, K, C + 1)
    assert seg.mask_logits.shape == (1, K, 3, 8, 12)  # 4x the 2x3 patch grid
    assert len(seg.aux) == model.config.head.num_layers
    assert seg.queries.shape == (1, K, model.config.head.hidden_dim)
    assert seg.query_embeddings.shape == (1, K, model.config.head.text_dim)
    assert out.geometry.points.shape == (1, 3, 16, 24, 3)


def test_render_starts_from_the_carried_queries():
    model = fake_model("tiny")
    memory, out_kf = model.update(images(N=2))
    frames = images(N=2)
    carried = out_kf.segmentation.queries
    out = model.render(frames, memory, carried)
    again = model.render(frames, memory, carried.clone())
    assert torch.equal(out.segmentation.mask_logits, again.segmentation.mask_logits)
    moved = model.render(frames, memory, carried + 0.5 * torch.randn_like(carried))
    assert not torch.allclose(moved.segmentation.mask_logits, out.segmentation.mask_logits)
    # the carried state is not the learned initial state
    learned = model.segment(out.geometry)
    assert not torch.allclose(learned.mask_logits, out.segmentation.mask_logits)
    with pytest.raises(ValueError, match="query state"):
        model.render(frames, memory, None)


@pytest.mark.parametrize("detach", [True, False])
def test_detaching_the_carried_queries_blocks_gradients_into_the_update_phase(detach):
    model = fake_model("tiny")
    memory, out_kf = model.update(images(N=2))
    out = model.render(images(N=2), memory.detach(), out_kf.segmentation.queries, detach_queries=detach)
    out.segmentation.mask_logits.sum().backward()
    # the bridge MLP runs in both phases; the query feature only at the start of the update phase
    query_feat_grad = model.head.decoder.query_feat.weight.grad
    if detach:
        assert query_feat_grad is None or torch.count_nonzero(query_feat_grad) == 0
    else:
        assert torch.count_nonzero(query_feat_grad) > 0


def test_update_can_continue_from_queries_and_memory():
    model = fake_model("tiny")
    memory, first = model.update(images(N=2))
    frame = images(N=1)
    memory2, second = model.update(frame, memory, first.segmentation.queries)
    assert memory2.shape[1] == memory.shape[1] + 1  # the fake memory holds frames
    assert second.segmentation.mask_logits.shape[2] == 1
    _, fresh = model.update(frame, memory)
    assert not torch.allclose(fresh.segmentation.mask_logits, second.segmentation.mask_logits)


def test_all_to_all_forward_and_frame_permutation():
    model = fake_model("tiny_all_to_all").double()
    x = images(N=4).double()
    perm = torch.tensor([3, 1, 0, 2])
    out = model.forward_all(x)
    out_perm = model(x[:, perm])
    torch.testing.assert_close(out_perm.segmentation.mask_logits, out.segmentation.mask_logits[:, :, perm])
    torch.testing.assert_close(out_perm.segmentation.class_logits, out.segmentation.class_logits)
    with pytest.raises(ValueError, match="online"):
        model.update(x)


def test_online_model_refuses_forward_all_and_bad_images():
    model = fake_model("tiny")
    with pytest.raises(ValueError, match="all-to-all"):
        model.forward_all(images())
    with pytest.raises(ValueError, match=r"\(B, N, 3, H, W\)"):
        model(torch.rand(3, 3, 16, 16))
    with pytest.raises(ValueError, match="255"):
        model(images() * 255)


def test_set_class_embeddings_changes_class_logits_only_and_updates_config():
    model = fake_model("tiny").eval()
    x = images(N=2)
    before = model(x).segmentation
    names = ["chair", "table", "lamp"]
    model.set_class_embeddings(torch.randn(3, model.config.head.text_dim), names, text_encoder="hash:32")
    after = model(x).segmentation
    assert after.class_logits.shape[-1] == 4
    assert torch.equal(after.mask_logits, before.mask_logits)
    assert torch.equal(after.query_embeddings, before.query_embeddings)
    assert model.class_names == names and model.config.head.num_classes == 3
    assert model.config.head.text_encoder == "hash:32"
    with pytest.raises(UserError, match="text space"):
        model.set_class_embeddings(torch.randn(2, 7), ["a", "b"])
    with pytest.raises(UserError, match="num_names"):
        model.set_class_embeddings(torch.randn(2, model.config.head.text_dim), ["a"])


def test_dense_class_head_option():
    model = fake_model("tiny", class_head="dense")
    seg = model(images(N=2)).segmentation
    assert seg.class_logits.shape[-1] == model.config.head.num_classes + 1
    assert seg.query_embeddings is None
    with pytest.raises(UserError, match="dense"):
        model.set_class_embeddings(torch.randn(2, 32), ["a", "b"])


def test_freeze_flags():
    model = fake_model("tiny")
    assert not any(p.requires_grad for p in model.backbone.encoder.parameters())
    assert all(p.requires_grad for p in model.backbone.decoder.parameters())
    assert all(p.requires_grad for p in model.head.parameters())
    model.set_trainable(encoder=False, decoder=False)
    assert not any(p.requires_grad for p in model.backbone.parameters())
    assert model.config.freeze_encoder and model.config.freeze_decoder
    config = pano3d_preset("tiny")
    config.freeze_decoder = True
    frozen = Pano3D(config, backbone=FakeBackbone(*config.feature_dims()))
    assert not any(p.requires_grad for p in frozen.backbone.parameters())


def test_segmentation_gradient_reaches_the_decoder_scaled():
    """Through the full model: the segmentation gradient on F_i is gamma x the unscaled one."""

    def dec_grad(gamma: float) -> torch.Tensor:
        torch.manual_seed(3)
        model = fake_model("tiny_all_to_all", grad_scale=gamma).double()
        geometry = model.backbone(images(N=2).double())
        geometry.dec_features.retain_grad()
        model.segment(geometry).mask_logits.square().mean().backward()
        return geometry.dec_features.grad

    assert torch.equal(dec_grad(0.1), 0.1 * dec_grad(1.0))


def test_config_round_trips_through_a_dict():
    from pano3d.config import from_dict, to_dict

    config = pano3d_preset("tiny_all_to_all")
    again = from_dict(Pano3DConfig, to_dict(config))
    assert again == config
    with pytest.raises(UserError, match="backbone_config"):
        from_dict(Pano3DConfig, {**to_dict(config), "backbone_config": {"no_such_key": 1}}).validate()
    with pytest.raises(UserError, match="num_heads"):
        HeadConfig(hidden_dim=30, num_heads=4).validate()


def test_sizes_and_class_metadata_for_inference():
    online = fake_model("tiny")
    assert online.patch_size == 16 and online.default_resolution == online.config.backbone_config["img_size"]
    all_to_all = fake_model("tiny_all_to_all")
    assert all_to_all.patch_size == 14 and all_to_all.default_resolution == 14 * 37
    assert online.thing_classes == [True] * online.config.head.num_classes
    assert online.logit_scale == pytest.approx(1 / 0.07, rel=1e-5)
    assert fake_model("tiny", class_head="dense").logit_scale is None
    online.set_class_embeddings(
        torch.randn(2, 32), ["wall", "chair"], thing_classes=[False, True], text_template="a photo of a {}."
    )
    assert online.thing_classes == [False, True]
    assert online.config.head.text_template == "a photo of a {}."
    with pytest.raises(UserError, match="thing_classes"):
        online.set_class_embeddings(torch.randn(2, 32), ["wall", "chair"], thing_classes=[True])
    online.set_class_embeddings(torch.randn(3, 32), ["a", "b", "c"])
    assert online.thing_classes == [True, True, True]  # flags of the old classes do not carry over
    with pytest.raises(UserError, match="thing_classes"):
        HeadConfig(num_classes=2, thing_classes=[True]).validate()
    with pytest.raises(UserError, match="text_template"):
        HeadConfig(text_template="no placeholder").validate()


def test_overrides_reach_head_and_backbone_sizes():
    from pano3d.config import apply_overrides

    config = apply_overrides(
        pano3d_preset("tiny_all_to_all"),
        ["head.num_queries=12", "backbone_config.dec_depth=2", "head.feature_mode=F"],
    )
    model = Pano3D(config)
    assert model.head.decoder.num_queries == 12 and model.head.bridge.mlp.fc1.in_features == 2 * 64
    assert model.backbone.config.dec_depth == 2
    with pytest.raises(UserError, match="'head.feature_mode'.*allowed values"):
        apply_overrides(config, ["head.feature_mode=G"])


@pytest.mark.parametrize("preset", ["tiny", "tiny_all_to_all"])
def test_named_parameter_groups_cover_every_parameter_once(preset):
    from pano3d.model.pano3d import PARAMETER_GROUPS

    model = Pano3D(pano3d_preset(preset))
    groups = model.parameter_groups()
    assert tuple(groups) == PARAMETER_GROUPS
    names = [n for names in groups.values() for n in names]
    assert sorted(names) == sorted(n for n, _ in model.named_parameters())
    assert len(names) == len(set(names))
    for group, module, prefix in (
        ("encoder", model.backbone.encoder, "backbone.encoder"),
        ("bridge", model.head.bridge, "head.bridge"),
        ("segmentation", model.head.decoder, "head.decoder"),
    ):
        assert set(groups[group]) == {n for n, _ in module.named_parameters(prefix=prefix)}
    assert groups["geometry_decoder"] and all(n.startswith("backbone.") for n in groups["geometry_decoder"])
