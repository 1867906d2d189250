"""Multi-view point sampling agrees with grid_sample and respects validity."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from pano3d.losses.point_sampling import (
    point_sample_views,
    sample_uncertain_points,
    sample_uniform_points,
    valid_point_weights,
)


def test_matches_grid_sample_per_view_for_both_paddings():
    values = torch.randn(4, 3, 5, 7)
    views = torch.randint(0, 3, (64,))
    coords = torch.rand(64, 2) * 1.2 - 0.1  # some points outside the image
    for padding in ("zeros", "border"):
        out = point_sample_views(values, views, coords, padding)
        for i in range(64):
            grid = (2 * coords[i] - 1).view(1, 1, 1, 2)
            ref = F.grid_sample(values[:, views[i]][None], grid, align_corners=False, padding_mode=padding)
            torch.testing.assert_close(out[:, i], ref[0, :, 0, 0], atol=1e-5, rtol=0)


def test_per_row_points_and_bool_maps():
    masks = torch.rand(3, 2, 6, 6) > 0.5
    views, coords = sample_uniform_points(10, 2, (3,))
    per_row = point_sample_views(masks, views, coords)
    for r in range(3):
        torch.testing.assert_close(
            per_row[r], point_sample_views(masks[r : r + 1].float(), views[r], coords[r])[0]
        )
    assert per_row.dtype == torch.float32


def test_same_normalised_point_reads_same_place_at_any_resolution():
    low = torch.arange(4.0).view(1, 1, 2, 2)  # 2x2 quadrants
    high = low.repeat_interleave(4, 2).repeat_interleave(4, 3)  # 8x8
    coords = torch.tensor([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9], [0.9, 0.9]])
    views = torch.zeros(4, dtype=torch.int64)
    torch.testing.assert_close(point_sample_views(high, views, coords), low.view(1, 4))


def test_valid_weights_and_uncertain_points_avoid_invalid_pixels():
    valid = torch.ones(2, 8, 8, dtype=torch.bool)
    valid[1] = False
    views = torch.tensor([0, 1])
    coords = torch.tensor([[0.5, 0.5], [0.5, 0.5]])
    assert valid_point_weights(valid, views, coords).tolist() == [[1.0, 0.0]]
    logits = torch.zeros(3, 2, 4, 4)  # maximal uncertainty everywhere, in both views
    g = torch.Generator().manual_seed(0)
    views, coords = sample_uncertain_points(logits, valid, 40, 3.0, 0.75, g)
    assert views.shape == (3, 40) and coords.shape == (3, 40, 2)
    assert (views[:, :30] == 0).all()  # the importance-sampled part only uses the valid view
