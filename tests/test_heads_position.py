"""2D sine positional encoding (DETR / Mask2Former, normalize=True)."""

from __future__ import annotations

import math

import pytest
import torch

from pano3d.heads import sine_position_encoding


def test_shape_and_range():
    pe = sine_position_encoding(3, 5, 16)
    assert pe.shape == (15, 16)
    assert pe.abs().max() <= 1.0


def test_matches_the_formula_for_one_entry():
    h, w, dim = 4, 6, 8
    pe = sine_position_encoding(h, w, dim, dtype=torch.float64)
    half = dim // 2
    row, col = 2, 5
    y = (row + 1) / (h + 1e-6) * 2 * math.pi
    x = (col + 1) / (w + 1e-6) * 2 * math.pi
    expected = []
    for coord in (y, x):
        for j in range(half):
            angle = coord / 10000 ** (2 * (j // 2) / half)
            expected.append(math.sin(angle) if j % 2 == 0 else math.cos(angle))
    assert torch.allclose(pe[row * w + col], torch.tensor(expected, dtype=torch.float64), atol=1e-12)


def test_rows_differ_and_columns_differ():
    pe = sine_position_encoding(4, 4, 32).reshape(4, 4, 32)
    assert not torch.allclose(pe[0, 0], pe[1, 0])
    assert not torch.allclose(pe[0, 0], pe[0, 1])
    # the y half depends only on the row, the x half only on the column
    assert torch.equal(pe[1, 0, :16], pe[1, 3, :16])
    assert torch.equal(pe[0, 2, 16:], pe[3, 2, 16:])


def test_rejects_dim_not_divisible_by_four():
    with pytest.raises(ValueError, match="divisible by 4"):
        sine_position_encoding(2, 2, 6)
