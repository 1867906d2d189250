"""The fast RoPE2D path (cached full-head tables, signed sin, no host sync) equals the CroCo formula."""

from __future__ import annotations

import torch

from pano3d.layers import RoPE2D, SelfAttention
from pano3d.layers.rope2d_positions import PositionsRoPE2D, RoPE2DPositions


def croco_rope(tokens: torch.Tensor, pos: torch.Tensor, base: float = 100.0) -> torch.Tensor:
    """croco.models.pos_embed.RoPE2D (pure PyTorch), in float64 as the reference."""

    def rotate_half(x):
        x1, x2 = x[..., : x.shape[-1] // 2], x[..., x.shape[-1] // 2 :]
        return torch.cat((-x2, x1), dim=-1)

    d = tokens.shape[-1] // 2
    inv_freq = 1.0 / (base ** (torch.arange(0, d, 2).double() / d))
    out = []
    for half, p in zip(tokens.double().split(d, dim=-1), (pos[..., 0], pos[..., 1])):
        freqs = p.double()[..., None] * inv_freq
        freqs = torch.cat((freqs, freqs), dim=-1)[:, None]
        out.append(half * freqs.cos() + rotate_half(half) * freqs.sin())
    return torch.cat(out, dim=-1)


def _grid(h: int, w: int) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return torch.stack((ys.flatten(), xs.flatten()), dim=-1)


def test_matches_croco_formula_for_plain_and_expanded_positions():
    rope = RoPE2D()
    tokens = torch.randn(3, 2, 12, 16)
    pos_plain = torch.randint(0, 30, (3, 12, 2))
    pos_expanded = _grid(3, 4)[None].expand(3, -1, -1)
    for pos in (pos_plain, pos_expanded):
        out = rope(tokens, pos)
        torch.testing.assert_close(out.double(), croco_rope(tokens, pos), rtol=0, atol=1e-5)


def test_tables_are_reused_for_the_same_positions_and_rebuilt_for_new_ones():
    rope = RoPE2D()
    pos = _grid(2, 3)[None].expand(4, -1, -1)
    first = rope.full_tables(pos, 8, torch.float32)
    assert rope.full_tables(pos, 8, torch.float32)[0] is first[0]
    assert first[0].shape == (1, 1, 6, 8)  # stride-0 batch: one layout
    other = pos.clone()
    assert rope.full_tables(other, 8, torch.float32)[0] is not first[0]
    assert rope.full_tables(other, 8, torch.float32)[0].shape == (4, 1, 6, 8)


def test_no_host_sync_runs_on_the_meta_device():
    rope = RoPE2D()
    tokens = torch.empty(2, 2, 6, 8, device="meta")
    pos = torch.empty(2, 6, 2, dtype=torch.long, device="meta")
    assert rope(tokens, pos).shape == tokens.shape


def test_positions_variant_matches_and_bf16_tables_use_float32_angles():
    rope = PositionsRoPE2D()
    frame = _grid(4, 5)
    tokens = torch.randn(2, 2, 40, 16)
    positions = RoPE2DPositions(frame, max_position=5, repeats=2)
    expected = croco_rope(tokens, frame.repeat(2, 1)[None].expand(2, -1, -1))
    torch.testing.assert_close(rope(tokens, positions).double(), expected, rtol=0, atol=1e-5)
    # bf16: the tables are float32 cos / sin rounded once, so the error is bf16 rounding only
    out = rope(tokens.bfloat16(), positions).double()
    assert (out - expected).abs().max() < 0.05


def test_attention_casts_q_and_k_back_to_v_dtype_under_autocast():
    attn = SelfAttention(32, 2, qk_norm=True, rope=RoPE2D()).eval()
    x = torch.randn(2, 6, 32)
    pos = _grid(2, 3)[None].expand(2, -1, -1)
    with torch.no_grad():
        ref = attn(x, pos)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = attn(x, pos)
    assert low.dtype == torch.bfloat16
    assert ((low.float() - ref).abs().max() / ref.abs().max()) < 2e-2
