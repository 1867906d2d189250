"""Hungarian matcher: optimal, robust to empty / oversized target sets and non-finite logits."""

from __future__ import annotations

import itertools

import pytest
import torch

from pano3d.errors import NonFiniteError
from pano3d.losses.matcher import HungarianMatcher, pairwise_bce, pairwise_dice, solve_assignment
from pano3d.losses.targets import Targets


def _random_targets(num_targets: int, num_views: int = 2, size: int = 8, num_classes: int = 4) -> Targets:
    masks = torch.rand(num_targets, num_views, size, size) > 0.6
    labels = torch.randint(0, num_classes, (num_targets,))
    return Targets(labels, masks, torch.ones(num_views, size, size, dtype=torch.bool))


def _brute_force(cost: torch.Tensor) -> float:
    k, m = cost.shape
    best = float("inf")
    if k >= m:
        for rows in itertools.permutations(range(k), m):
            best = min(best, sum(float(cost[r, c]) for c, r in enumerate(rows)))
    else:
        for cols in itertools.permutations(range(m), k):
            best = min(best, sum(float(cost[r, c]) for r, c in enumerate(cols)))
    return best


@pytest.mark.parametrize("num_queries,num_targets", [(5, 3), (4, 4), (3, 5), (2, 6)])
def test_assignment_is_optimal(num_queries, num_targets):
    matcher = HungarianMatcher(num_points=64)
    for seed in range(3):
        torch.manual_seed(seed)
        class_logits = torch.randn(1, num_queries, 5)
        mask_logits = torch.randn(1, num_queries, 2, 4, 4) * 3
        targets = [_random_targets(num_targets)]
        ((rows, cols),) = matcher(
            class_logits, mask_logits, targets, generator=torch.Generator().manual_seed(1)
        )
        cost = matcher.cost_matrix(
            class_logits[0], mask_logits[0], targets[0], torch.Generator().manual_seed(1)
        )
        assert rows.numel() == min(num_queries, num_targets)
        assert len(set(rows.tolist())) == rows.numel() and len(set(cols.tolist())) == cols.numel()
        assert float(cost[rows, cols].sum()) == pytest.approx(_brute_force(cost), abs=1e-5)


def test_no_targets_gives_empty_match():
    matcher = HungarianMatcher(num_points=16)
    empty = Targets(
        torch.zeros(0, dtype=torch.int64),
        torch.zeros(0, 2, 8, 8, dtype=torch.bool),
        torch.ones(2, 8, 8, dtype=torch.bool),
    )
    ((rows, cols),) = matcher(torch.randn(1, 3, 5), torch.randn(1, 3, 2, 4, 4), [empty])
    assert rows.shape == (0,) and cols.shape == (0,) and rows.dtype == torch.int64


def test_recovers_planted_permutation():
    num_queries, num_targets = 6, 4
    targets = _random_targets(num_targets, size=4)
    perm = torch.tensor([4, 0, 5, 2])  # target m is predicted by query perm[m]
    mask_logits = torch.full((1, num_queries, 2, 4, 4), -20.0)
    class_logits = torch.full((1, num_queries, 5), -10.0)
    class_logits[0, :, -1] = 10.0
    for m in range(num_targets):
        mask_logits[0, perm[m]] = targets.masks[m].float() * 40 - 20
        class_logits[0, perm[m], targets.labels[m]] = 10.0
        class_logits[0, perm[m], -1] = -10.0
    ((rows, cols),) = HungarianMatcher(num_points=256)(class_logits, mask_logits, [targets])
    assert dict(zip(cols.tolist(), rows.tolist())) == {m: int(perm[m]) for m in range(num_targets)}


def test_invalid_pixels_do_not_change_the_cost():
    targets = _random_targets(3)
    masks = targets.masks.clone()
    masks[:, 1] = ~masks[:, 1]  # GT in view 1 changes ...
    valid = targets.valid.clone()
    valid[1] = False  # ... but view 1 is invalid
    a = Targets(targets.labels, targets.masks & valid, valid)
    b = Targets(targets.labels, masks & valid, valid)
    class_logits, mask_logits = torch.randn(4, 5), torch.randn(4, 2, 4, 4)
    matcher = HungarianMatcher(num_points=128)
    cost_a = matcher.cost_matrix(class_logits, mask_logits, a, torch.Generator().manual_seed(3))
    mask_logits[:, 1] = 100.0  # predictions in the invalid view do not matter either
    cost_b = matcher.cost_matrix(class_logits, mask_logits, b, torch.Generator().manual_seed(3))
    torch.testing.assert_close(cost_a, cost_b)


def test_costs_are_float32_for_low_precision_logits():
    targets = _random_targets(2)
    cost = HungarianMatcher(num_points=32).cost_matrix(
        torch.randn(3, 5).bfloat16(), torch.randn(3, 2, 4, 4).bfloat16(), targets
    )
    assert cost.dtype == torch.float32 and torch.isfinite(cost).all()


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_logits_raise_naming_the_layer(bad):
    mask_logits = torch.randn(1, 3, 2, 4, 4)
    mask_logits[0, 1, 0, 2, 2] = bad
    with pytest.raises(NonFiniteError, match="decoder layer 4.*mask logits"):
        HungarianMatcher(num_points=16)(torch.randn(1, 3, 5), mask_logits, [_random_targets(2)], layer="4")
    class_logits = torch.randn(1, 3, 5)
    class_logits[0, 0, 0] = bad
    with pytest.raises(NonFiniteError, match="decoder layer 0.*class logits"):
        HungarianMatcher(num_points=16)(
            class_logits, torch.randn(1, 3, 2, 4, 4), [_random_targets(2)], layer="0"
        )


def test_pairwise_costs_match_definitions():
    logits = torch.randn(3, 10)
    targets = (torch.rand(2, 10) > 0.5).float()
    bce = pairwise_bce(logits, targets)
    dice = pairwise_dice(logits, targets)
    for k in range(3):
        for m in range(2):
            ref = torch.nn.functional.binary_cross_entropy_with_logits(logits[k], targets[m])
            torch.testing.assert_close(bce[k, m], ref)
            p = logits[k].sigmoid()
            torch.testing.assert_close(
                dice[k, m], 1 - (2 * (p * targets[m]).sum() + 1) / (p.sum() + targets[m].sum() + 1)
            )
    rows, cols = solve_assignment(torch.tensor([[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]]))
    assert rows.tolist() == [0, 1] and cols.tolist() == [1, 0]
