"""Mask decoder: deep supervision, attention-mask semantics, frame permutation, carried queries."""

from __future__ import annotations

import pytest
import torch

from pano3d.heads import HeadConfig, MaskDecoder, Pano3DHead, TextClassHead, attention_block_mask
from pano3d.heads.mask_decoder import CrossAttentionLayer

D, HEADS = 16, 2


def make_decoder(num_layers: int = 3, num_queries: int = 5, frame_embedding: bool = False) -> MaskDecoder:
    return MaskDecoder(D, 8, HEADS, 32, num_layers, num_queries, TextClassHead(D, 6, 4), frame_embedding, 8)


def inputs(B=1, N=3, h=2, w=3, dtype=torch.float32):
    return torch.randn(B, N, h, w, D, dtype=dtype), torch.randn(B, N, 4 * h, 4 * w, 8, dtype=dtype)


@pytest.mark.parametrize("num_layers", [0, 1, 4])
def test_one_prediction_before_the_first_layer_and_after_each(num_layers):
    decoder = make_decoder(num_layers)
    tokens, mask_features = inputs(B=2)
    out = decoder(tokens, mask_features)
    assert len(out.aux) + 1 == num_layers + 1
    assert out.class_logits.shape == (2, 5, 5)
    assert out.mask_logits.shape == (2, 5, 3, 8, 12)
    assert out.queries.shape == (2, 5, D) and out.query_embeddings.shape == (2, 5, 6)
    for class_logits, mask_logits in out.aux:
        assert class_logits.shape == out.class_logits.shape and mask_logits.shape == out.mask_logits.shape


def test_first_prediction_comes_from_the_learned_queries_before_any_layer():
    decoder = make_decoder(2)
    tokens, mask_features = inputs()
    out = decoder(tokens, mask_features)
    state = decoder.query_feat.weight[None]
    class_logits, mask_logits, _ = decoder._predict(state, mask_features)
    assert torch.equal(out.aux[0][0], class_logits) and torch.equal(out.aux[0][1], mask_logits)
    # the prediction before layer 1 does not see the tokens at all
    other = decoder(tokens + 1.0, mask_features)
    assert torch.equal(other.aux[0][1], out.aux[0][1])
    assert not torch.allclose(other.mask_logits, out.mask_logits)


def test_attention_block_mask_semantics():
    # B=1, K=3, N=2, masks at 4x a 2x2 patch grid
    logits = torch.full((1, 3, 2, 8, 8), -5.0)
    logits[0, 0, 0, :4, :4] = 5.0  # query 0: top-left patch of frame 0
    logits[0, 1, 1] = 5.0  # query 1: all of frame 1
    logits[0, 1, 1, 4:, 4:] = 0.0  # sigmoid(0) = 0.5 is not blocked
    # query 2: negative everywhere -> fully blocked row -> reset to attend everywhere
    blocked = attention_block_mask(logits, (2, 2), num_heads=HEADS)
    assert blocked.shape == (1 * HEADS, 3, 2 * 2 * 2) and blocked.dtype == torch.bool
    assert torch.equal(blocked[0], blocked[1])  # repeated per head
    token_frame0 = torch.tensor([False, True, True, True])
    assert torch.equal(blocked[0, 0], torch.cat((token_frame0, torch.ones(4, dtype=torch.bool))))
    assert torch.equal(
        blocked[0, 1], torch.cat((torch.ones(4, dtype=torch.bool), torch.zeros(4, dtype=torch.bool)))
    )
    assert not blocked[0, 2].any()


def test_attention_block_mask_per_head_layout_is_batch_major():
    logits = torch.randn(2, 4, 1, 8, 8)
    logits[1] = -logits[0]
    blocked = attention_block_mask(logits, (2, 2), num_heads=3)
    assert torch.equal(blocked[0], blocked[2]) and torch.equal(blocked[3], blocked[5])


def test_blocked_tokens_do_not_reach_the_query():
    layer = CrossAttentionLayer(D, HEADS).eval()
    queries, query_pos = torch.randn(1, 2, D), torch.randn(1, 2, D)
    memory = torch.randn(1, 6, D)
    blocked = torch.zeros(HEADS, 2, 6, dtype=torch.bool)
    blocked[:, 0, 4:] = True  # query 0 may not see tokens 4, 5
    out = layer(queries, query_pos, memory, memory, blocked)
    changed = memory.clone()
    changed[0, 4:] += 10.0
    out_changed = layer(queries, query_pos, changed, changed, blocked)
    assert torch.allclose(out[0, 0], out_changed[0, 0], atol=1e-6)
    assert not torch.allclose(out[0, 1], out_changed[0, 1], atol=1e-3)


def test_next_layer_uses_the_previous_prediction_as_attention_mask(monkeypatch):
    decoder = make_decoder(2)
    tokens, mask_features = inputs()
    seen = []
    original = attention_block_mask

    def spy(mask_logits, grid, num_heads):
        seen.append(mask_logits)
        return original(mask_logits, grid, num_heads)

    monkeypatch.setattr("pano3d.heads.mask_decoder.attention_block_mask", spy)
    out = decoder(tokens, mask_features)
    assert len(seen) == 2
    assert torch.equal(seen[0], out.aux[0][1]) and torch.equal(seen[1], out.aux[1][1])


def test_permuting_frames_permutes_masks_and_keeps_classes():
    torch.manual_seed(1)
    head = Pano3DHead(
        HeadConfig(bridge_hidden_dim=16, hidden_dim=D, mask_dim=8, num_heads=HEADS, ffn_dim=32, num_layers=3,
                   num_queries=6, num_classes=4, text_dim=6),
        5, 7,
    ).double()  # fmt: skip
    enc, dec = (
        torch.randn(1, 4, 2, 3, 5, dtype=torch.float64),
        torch.randn(1, 4, 2, 3, 7, dtype=torch.float64),
    )
    perm = torch.tensor([2, 0, 3, 1])
    out = head(enc, dec)
    out_perm = head(enc[:, perm], dec[:, perm])
    torch.testing.assert_close(out_perm.mask_logits, out.mask_logits[:, :, perm], rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(out_perm.class_logits, out.class_logits, rtol=1e-9, atol=1e-9)


def test_learned_frame_embedding_breaks_frame_symmetry_and_is_bounded():
    decoder = make_decoder(2, frame_embedding=True).double()
    tokens, mask_features = inputs(N=2, dtype=torch.float64)
    swapped = decoder(tokens.flip(1), mask_features.flip(1))
    out = decoder(tokens, mask_features)
    assert not torch.allclose(swapped.class_logits, out.class_logits)
    with pytest.raises(ValueError, match="frame embedding"):
        decoder(*inputs(N=9, dtype=torch.float64))


def test_starting_from_given_queries():
    decoder = make_decoder(2)
    tokens, mask_features = inputs()
    learned = decoder(tokens, mask_features)
    same = decoder(tokens, mask_features, decoder.query_feat.weight[None].clone())
    assert torch.equal(same.mask_logits, learned.mask_logits)
    other = decoder(tokens, mask_features, torch.randn(1, 5, D))
    assert not torch.allclose(other.mask_logits, learned.mask_logits)
    with pytest.raises(ValueError, match="initial queries"):
        decoder(tokens, mask_features, torch.randn(1, 4, D))


def test_aux_predictions_are_kept_in_training_mode_only_unless_asked():
    decoder = make_decoder(3)
    tokens, mask_features = inputs()
    train_out = decoder(tokens, mask_features)
    decoder.eval()
    eval_out = decoder(tokens, mask_features)
    assert len(train_out.aux) == 3 and eval_out.aux == []
    assert torch.equal(eval_out.mask_logits, train_out.mask_logits)
    assert len(decoder(tokens, mask_features, keep_aux=True).aux) == 3
