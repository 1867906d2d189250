"""Building blocks of the all-to-all backbone: cached-table RoPE, SVD rotation, pixel-shuffle head."""

from __future__ import annotations

import math

import torch

from pano3d.backbones.all_to_all.decoder import patch_positions
from pano3d.backbones.all_to_all.point_camera_heads import LinearPts3d, svd_orthogonalize
from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.rope2d_positions import PositionsRoPE2D, RoPE2DPositions


def test_positions_rope_equals_rope2d_for_frame_and_tiled_layouts():
    rope, reference = PositionsRoPE2D(base=100.0), RoPE2D(base=100.0)
    frame_pos = patch_positions(3, 4, num_special=5, device=torch.device("cpu"))
    positions = RoPE2DPositions(frame_pos, max_position=4)
    tokens = torch.randn(6, 2, frame_pos.shape[0], 16)
    expected = reference(tokens, frame_pos.expand(6, -1, -1))
    assert torch.allclose(rope(tokens, positions), expected, atol=1e-6)
    tiled = positions.tiled(3)
    long_tokens = torch.randn(2, 2, 3 * frame_pos.shape[0], 32)
    expected = reference(long_tokens, frame_pos.repeat(3, 1).expand(2, -1, -1))
    assert torch.allclose(rope(long_tokens, tiled), expected, atol=1e-6)
    assert torch.allclose(rope(long_tokens, frame_pos.repeat(3, 1)[None].expand(2, -1, -1)), expected)


def test_positions_rope_tables_are_cached_per_head_dim_and_dtype():
    rope = PositionsRoPE2D()
    positions = RoPE2DPositions(patch_positions(2, 2, 1, torch.device("cpu")), max_position=2)
    first = positions.tables(rope, 8, torch.float32)
    assert positions.tables(rope, 8, torch.float32)[0] is first[0]
    assert positions.tables(rope, 16, torch.float32)[0].shape == (5, 16)
    assert positions.tiled(3).tables(rope, 8, torch.float32)[0] is first[0]
    assert len(positions.tiled(3)) == 15
    assert positions.tables(rope, 8, torch.bfloat16)[0].dtype == torch.bfloat16


def test_patch_positions_layout():
    pos = patch_positions(2, 3, num_special=2, device=torch.device("cpu"))
    assert pos.tolist() == [[0, 0], [0, 0], [1, 1], [1, 2], [1, 3], [2, 1], [2, 2], [2, 3]]


def _rotation(axis: torch.Tensor, angle: float) -> torch.Tensor:
    x, y, z = (axis / axis.norm()).tolist()
    k = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return torch.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def test_svd_orthogonalize_returns_rotations_and_keeps_rotations():
    matrices = torch.randn(64, 3, 3)
    rotations = svd_orthogonalize(matrices)
    assert torch.allclose(rotations @ rotations.transpose(-1, -2), torch.eye(3).expand(64, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rotations), torch.ones(64), atol=1e-5)
    exact = torch.stack([_rotation(torch.randn(3), a) for a in (0.3, 1.2, 2.9)])
    assert torch.allclose(svd_orthogonalize(exact), exact, atol=1e-5)
    # scaling rows does not change the result (rows are normalised first)
    assert torch.allclose(svd_orthogonalize(exact * torch.tensor([2.0, 0.5, 3.0])[:, None]), exact, atol=1e-5)


def test_linear_pts3d_places_each_patch_value_at_its_pixel():
    head = LinearPts3d(patch_size=2, in_dim=4, out_dim=1)
    tokens = torch.randn(1, 6, 4)  # a 2 x 3 patch grid
    out = head(tokens, (2, 3))
    assert out.shape == (1, 4, 6, 1)
    values = head.proj(tokens)  # (1, 6, 4): per patch, the 2 x 2 pixels in row-major order
    patch = 4  # grid row 1, col 1
    assert torch.allclose(out[0, 2:4, 2:4, 0].flatten(), values[0, patch])
