import torch

from pano3d.layers import RoPE2D, SelfAttention


def _rope_reference(t, pos, base=100.0):
    """Direct per-token rotation, written independently of the cached implementation."""
    d = t.shape[-1] // 2
    out = []
    for half, p in ((t[..., :d], pos[..., 0]), (t[..., d:], pos[..., 1])):
        inv = 1.0 / (base ** (torch.arange(0, d, 2).double() / d))
        ang = p.double()[..., None] * inv  # (B, T, d/2)
        cos, sin = ang.cos()[:, None], ang.sin()[:, None]
        a, b = half[..., : d // 2].double(), half[..., d // 2 :].double()
        out.append(torch.cat((a * cos - b * sin, b * cos + a * sin), -1))
    return torch.cat(out, -1).float()


def test_rope_matches_rotation_formula():
    t = torch.randn(2, 3, 6, 16)
    pos = torch.randint(0, 9, (2, 6, 2))
    assert torch.allclose(RoPE2D()(t, pos), _rope_reference(t, pos), atol=1e-5)


def test_rope_relative_property():
    """<R(p)q, R(p')k> depends only on p - p' (per axis)."""
    rope = RoPE2D()
    q, k = torch.randn(1, 1, 1, 8), torch.randn(1, 1, 1, 8)
    p1, p2 = torch.tensor([[[3, 5]]]), torch.tensor([[[1, 2]]])
    d1 = (rope(q, p1) * rope(k, p2)).sum()
    d2 = (rope(q, p1 + 4) * rope(k, p2 + 4)).sum()
    assert torch.allclose(d1, d2, atol=1e-5)


def test_self_attention_shapes_and_permutation_equivariance():
    attn = SelfAttention(32, 4, qk_norm=True).eval()
    x = torch.randn(2, 7, 32)
    perm = torch.randperm(7)
    assert attn(x).shape == (2, 7, 32)
    assert torch.allclose(attn(x)[:, perm], attn(x[:, perm]), atol=1e-5)
