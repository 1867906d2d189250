"""Class heads: text similarity with a swappable frozen matrix, and the dense ablation."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from pano3d.heads import DenseClassHead, HeadConfig, Pano3DHead, TextClassHead


def test_text_logits_are_scaled_cosine_plus_no_object():
    head = TextClassHead(8, 4, 3)
    with torch.no_grad():
        head.no_object_logit.fill_(0.7)
    queries = torch.randn(2, 5, 8)
    logits, embeddings = head(queries)
    assert logits.shape == (2, 5, 4) and embeddings.shape == (2, 5, 4)
    cosine = F.normalize(embeddings, dim=-1) @ F.normalize(head.class_embeddings, dim=-1).T
    torch.testing.assert_close(logits[..., :3], cosine / 0.07)
    assert torch.all(logits[..., 3] == 0.7)
    assert head.logit_scale.item() == pytest.approx(math.log(1 / 0.07))


def test_class_matrix_is_a_normalised_frozen_buffer():
    head = TextClassHead(8, 4, 3)
    assert "class_embeddings" in head.state_dict()
    assert "class_embeddings" not in dict(head.named_parameters())
    torch.testing.assert_close(head.class_embeddings.norm(dim=-1), torch.ones(3))
    head.set_class_embeddings(torch.randn(6, 4) * 5)
    assert head.num_classes == 6
    torch.testing.assert_close(head.class_embeddings.norm(dim=-1), torch.ones(6))
    with pytest.raises(ValueError, match="num_classes"):
        head.set_class_embeddings(torch.randn(6, 5))


def test_swapping_the_matrix_changes_class_logits_and_nothing_else():
    head = Pano3DHead(
        HeadConfig(bridge_hidden_dim=16, hidden_dim=16, mask_dim=8, num_heads=2, ffn_dim=32, num_layers=2,
                   num_queries=4, num_classes=3, text_dim=6),
        5, 7,
    )  # fmt: skip
    enc, dec = torch.randn(1, 2, 2, 2, 5), torch.randn(1, 2, 2, 2, 7)
    before = head(enc, dec)
    head.decoder.class_head.set_class_embeddings(torch.randn(9, 6))
    after = head(enc, dec)
    assert after.class_logits.shape == (1, 4, 10)
    assert torch.equal(after.mask_logits, before.mask_logits)
    assert torch.equal(after.queries, before.queries)
    assert torch.equal(after.query_embeddings, before.query_embeddings)
    for (_, m_before), (_, m_after) in zip(before.aux, after.aux):
        assert torch.equal(m_before, m_after)


def test_dense_head_is_learnable_and_has_no_text_space():
    head = DenseClassHead(8, 3)
    logits, embeddings = head(torch.randn(2, 5, 8))
    assert logits.shape == (2, 5, 4) and embeddings is None
    assert head.class_embed.weight.requires_grad
