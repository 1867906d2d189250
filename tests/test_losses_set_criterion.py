"""Set criterion: zero for a perfect prediction, deep supervision, validity, robustness."""

from __future__ import annotations

import pytest
import torch

from pano3d.errors import NonFiniteError
from pano3d.losses.config import SetCriterionConfig
from pano3d.losses.set_criterion import SetCriterion
from pano3d.losses.targets import Targets, restrict_targets

NUM_CLASSES = 4
CONFIG = SetCriterionConfig(num_points=256, match_num_points=256)


def _targets(num_targets: int = 3, views: int = 2, size: int = 8) -> Targets:
    # disjoint blocky masks: each target owns full 2x2 cells so low-res logits can represent it
    cells = torch.randint(0, num_targets + 1, (views, size // 2, size // 2))
    cells = cells.repeat_interleave(2, 1).repeat_interleave(2, 2)
    masks = torch.stack([cells == m + 1 for m in range(num_targets)])
    labels = torch.randint(0, NUM_CLASSES, (num_targets,))
    return Targets(labels, masks, torch.ones(views, size, size, dtype=torch.bool))


def _perfect_prediction(
    targets: Targets, num_queries: int, order: torch.Tensor, stride: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits (at 1/stride of the mask resolution) reproducing `targets`, query order[m] for target m."""
    masks = targets.masks[:, :, ::stride, ::stride].float()
    mask_logits = torch.full((1, num_queries, *masks.shape[1:]), -30.0)
    class_logits = torch.full((1, num_queries, NUM_CLASSES + 1), -30.0)
    class_logits[0, :, -1] = 30.0
    for m in range(targets.num_targets):
        mask_logits[0, order[m]] = masks[m] * 60 - 30
        class_logits[0, order[m], targets.labels[m]] = 30.0
        class_logits[0, order[m], -1] = -30.0
    return class_logits, mask_logits


def test_perfect_prediction_has_zero_loss():
    # target m fills view m entirely: no mask boundary inside a view, so interpolation is exact
    masks = torch.eye(3, dtype=torch.bool)[:, :, None, None].expand(3, 3, 8, 8)
    targets = Targets(torch.tensor([2, 0, 3]), masks, torch.ones(3, 8, 8, dtype=torch.bool))
    class_logits, mask_logits = _perfect_prediction(targets, 5, torch.tensor([3, 0, 4]), stride=2)
    criterion = SetCriterion(NUM_CLASSES, CONFIG)
    out = criterion([(class_logits, mask_logits)], [targets], torch.Generator().manual_seed(0))
    for key in ("loss_ce", "loss_bce", "loss_dice", "loss_sem"):
        assert float(out.losses[key]) < 1e-6, key
    rows, cols = out.indices[0]
    assert dict(zip(cols.tolist(), rows.tolist())) == {0: 3, 1: 0, 2: 4}
    noisy = criterion([(class_logits, mask_logits + 40 * torch.randn_like(mask_logits))], [targets])
    assert float(noisy.losses["loss_bce"]) > 0.1 and float(noisy.losses["loss_dice"]) > 0.01


def test_deep_supervision_names_terms_per_layer_and_sums_weighted_total():
    targets = [_targets(), _targets(2)]
    layers = [
        (torch.randn(2, 6, NUM_CLASSES + 1), torch.randn(2, 6, 2, 4, 4, requires_grad=True)) for _ in range(3)
    ]
    out = SetCriterion(NUM_CLASSES, CONFIG)(layers, targets, torch.Generator().manual_seed(0))
    expected = {f"loss_{t}{s}" for t in ("ce", "bce", "dice") for s in ("", "_0", "_1")} | {"loss_sem"}
    assert set(out.losses) == expected
    c = CONFIG
    total = sum(
        c.class_weight * out.losses[f"loss_ce{s}"]
        + c.bce_weight * out.losses[f"loss_bce{s}"]
        + c.dice_weight * out.losses[f"loss_dice{s}"]
        for s in ("", "_0", "_1")
    )
    torch.testing.assert_close(out.total, total)
    out.total.backward()
    for _, mask_logits in layers:
        assert mask_logits.grad is not None and torch.isfinite(mask_logits.grad).all()
    single = SetCriterion(
        NUM_CLASSES, SetCriterionConfig(num_points=64, match_num_points=64, deep_supervision=False)
    )
    assert set(single(layers, targets).losses) == {"loss_ce", "loss_bce", "loss_dice", "loss_sem"}


def test_no_targets_supervises_only_no_object():
    empty = Targets(
        torch.zeros(0, dtype=torch.int64),
        torch.zeros(0, 2, 8, 8, dtype=torch.bool),
        torch.ones(2, 8, 8, dtype=torch.bool),
    )
    class_logits = torch.randn(1, 4, NUM_CLASSES + 1, requires_grad=True)
    out = SetCriterion(NUM_CLASSES, CONFIG)([(class_logits, torch.randn(1, 4, 2, 4, 4))], [empty])
    assert float(out.losses["loss_bce"]) == 0.0 and float(out.losses["loss_dice"]) == 0.0
    ref = torch.nn.functional.cross_entropy(class_logits[0], torch.full((4,), NUM_CLASSES))
    torch.testing.assert_close(out.losses["loss_ce"], ref)  # weighted mean: all queries no-object
    out.total.backward()
    assert torch.isfinite(class_logits.grad).all()


def test_invalid_view_never_contributes():
    targets = _targets()
    valid = targets.valid.clone()
    valid[1] = False
    targets = restrict_targets(targets, valid)
    class_logits, mask_logits = torch.randn(1, 5, NUM_CLASSES + 1), torch.randn(1, 5, 2, 4, 4)
    criterion = SetCriterion(NUM_CLASSES, CONFIG)
    a = criterion([(class_logits, mask_logits)], [targets], torch.Generator().manual_seed(5))
    mask_logits[:, :, 1] = torch.randn(5, 4, 4) * 50
    b = criterion([(class_logits, mask_logits)], [targets], torch.Generator().manual_seed(5))
    for key in a.losses:
        torch.testing.assert_close(a.losses[key], b.losses[key])


def test_phase_stacked_class_logits_average_the_class_loss():
    targets = _targets()
    class_logits, mask_logits = _perfect_prediction(targets, 5, torch.tensor([0, 1, 2]))
    wrong = class_logits.flip(-1)
    stacked = torch.stack([class_logits, wrong], dim=1)  # (B, S=2, K, C+1)
    criterion = SetCriterion(NUM_CLASSES, CONFIG)
    indices = criterion.matcher(stacked, mask_logits, [targets])
    both = criterion.class_loss(stacked, [targets], indices)
    one = criterion.class_loss(class_logits, [targets], indices)
    other = criterion.class_loss(wrong, [targets], indices)
    torch.testing.assert_close(both, (one + other) / 2)  # same weights in both phases
    assert float(one) < float(both) < float(other)


def test_non_finite_prediction_names_the_layer():
    targets = [_targets()]
    good = (torch.randn(1, 5, NUM_CLASSES + 1), torch.randn(1, 5, 2, 4, 4))
    bad_masks = torch.randn(1, 5, 2, 4, 4)
    bad_masks[0, 2, 1, 0, 0] = float("nan")
    criterion = SetCriterion(NUM_CLASSES, CONFIG)
    with pytest.raises(NonFiniteError, match="decoder layer 1:"):
        criterion([good, (good[0], bad_masks), good], targets)
    with pytest.raises(NonFiniteError, match=r"decoder layer 2 \(final\)"):
        criterion([good, good, (good[0], bad_masks)], targets)
