"""Dense auxiliary losses: values on hand-made cases, ignore labels, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from pano3d.heads.dense_aux import DenseAuxHead
from pano3d.losses.dense_aux import (
    DenseAuxLossConfig,
    dense_aux_losses,
    dense_class_loss,
    discriminative_loss,
    nearest_labels,
    panoptic_ids,
    scale_invariant_depth_loss,
)


def test_dense_class_loss_is_cross_entropy_with_ignore():
    logits = torch.zeros(1, 1, 2, 2, 3)
    logits[..., 0, 0, 1] = 5.0
    semantic = torch.tensor([[[[1, -1], [-1, -1]]]])
    expected = -torch.log_softmax(torch.tensor([0.0, 5.0, 0.0]), 0)[1]
    assert torch.allclose(dense_class_loss(logits, semantic), expected)


def test_dense_class_loss_upsamples_to_the_labels():
    logits = torch.randn(2, 3, 4, 6, 5, requires_grad=True)
    semantic = torch.randint(-1, 5, (2, 3, 16, 24))
    loss = dense_class_loss(logits, semantic)
    loss.backward()
    assert math.isfinite(float(loss.detach())) and logits.grad.abs().sum() > 0


def test_depth_loss_is_zero_for_any_global_scale_with_lambda_one():
    depth = torch.rand(1, 2, 8, 8) * 4 + 0.5
    depth[0, 0, 0, 0] = 0.0  # invalid
    log_depth = torch.log(depth.clamp(min=1e-3) * 3.7)
    assert float(scale_invariant_depth_loss(log_depth, depth, lam=1.0)) < 1e-3
    assert float(scale_invariant_depth_loss(log_depth + torch.randn_like(log_depth), depth, lam=1.0)) > 0.3


def test_discriminative_loss_is_low_for_separated_segments_and_high_for_merged():
    semantic = torch.zeros(1, 1, 4, 4, dtype=torch.long)
    semantic[..., :, 2:] = 3
    instance = torch.zeros(1, 1, 4, 4, dtype=torch.long)
    instance[..., :, 2:] = 7  # one thing instance on the right, stuff class 0 on the left
    separated = torch.zeros(1, 1, 4, 4, 2)
    separated[..., :, 2:, 0] = 5.0
    merged = torch.zeros(1, 1, 4, 4, 2)
    cfg = DenseAuxLossConfig(regularization=0.0)
    assert float(discriminative_loss(separated, semantic, instance, cfg)) == pytest.approx(0.0)
    assert float(discriminative_loss(merged, semantic, instance, cfg)) == pytest.approx((2 * 1.5) ** 2)


def test_panoptic_ids_and_nearest_labels():
    semantic = torch.tensor([[0, 3], [-1, 3]])
    instance = torch.tensor([[0, 5], [0, 6]])
    ids = panoptic_ids(semantic, instance)
    assert ids[0, 1] == 5 and ids[1, 1] == 6 and ids[1, 0] == -1 and ids[0, 0] > 1_000_000
    big = torch.arange(16).reshape(4, 4)
    assert nearest_labels(big, (2, 2)).tolist() == [[5, 7], [13, 15]]


def test_all_terms_from_the_head_read_outs_have_gradients():
    head = DenseAuxHead(mask_dim=8, text_dim=6, embed_dim=4)
    features = torch.randn(1, 2, 4, 4, 8, requires_grad=True)
    outputs = head(features, torch.nn.functional.normalize(torch.randn(5, 6), dim=-1))
    batch = {
        "semantic": torch.randint(0, 5, (1, 2, 16, 16)),
        "instance": torch.randint(0, 3, (1, 2, 16, 16)),
        "depth": torch.rand(1, 2, 16, 16) + 0.5,
    }
    losses = dense_aux_losses(outputs, batch, DenseAuxLossConfig(depth_weight=1.0))
    assert set(losses) == {"dense_class", "dense_embed", "dense_depth"}
    sum(losses.values()).backward()
    assert features.grad.abs().sum() > 0
    assert set(dense_aux_losses(outputs, batch, DenseAuxLossConfig(embed_weight=0.0))) == {"dense_class"}
