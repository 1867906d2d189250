"""Loss configs round-trip through the typed config helpers and reject bad values; total loss."""

from __future__ import annotations

import pytest
import torch

from pano3d.config import apply_overrides, from_dict, to_dict
from pano3d.errors import UserError
from pano3d.losses import LossConfig, total_loss


def test_defaults_are_the_paper_values_and_round_trip():
    cfg = LossConfig()
    s = cfg.set_criterion
    assert (s.class_weight, s.dice_weight, s.bce_weight, s.eos_coef) == (2.0, 2.0, 5.0, 0.1)
    assert (s.num_points, s.oversample_ratio, s.importance_sample_ratio) == (12544, 3.0, 0.75)
    assert cfg.online.alpha == 0.2 and cfg.lambda_geo == 10.0 and cfg.two_phase.min_overlap == 0.05
    assert from_dict(LossConfig, to_dict(cfg)) == cfg
    changed = apply_overrides(cfg, ["set_criterion.dice_weight=5", "online.metric_scale=true"])
    assert changed.set_criterion.dice_weight == 5 and changed.online.metric_scale is True
    cfg.validate()


@pytest.mark.parametrize(
    "override,key",
    [
        ("set_criterion.importance_sample_ratio=1.5", "importance_sample_ratio"),
        ("set_criterion.oversample_ratio=0.5", "oversample_ratio"),
        ("online.alpha=-1", "online.alpha"),
        ("all_to_all.huber_delta=0", "huber_delta"),
        ("two_phase.num_update_views=0", "num_update_views"),
        ("lambda_geo=-2", "lambda_geo"),
    ],
)
def test_validation_names_the_key(override, key):
    with pytest.raises(UserError, match=key):
        apply_overrides(LossConfig(), [override]).validate()


def test_total_loss_weights_geometry():
    geo, sem = torch.tensor(0.5, requires_grad=True), torch.tensor(2.0, requires_grad=True)
    total = total_loss(geo, sem)
    assert float(total.detach()) == 7.0
    total.backward()
    assert float(geo.grad) == 10.0 and float(sem.grad) == 1.0
    assert float(total_loss(geo, sem, lambda_geo=1.0).detach()) == 2.5
