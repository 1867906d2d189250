"""Panoptic targets from semantic / instance label maps."""

from __future__ import annotations

import pytest
import torch

from pano3d.errors import UserError
from pano3d.losses.targets import build_batch_targets, build_targets, restrict_targets

THINGS = [False, True, True]  # class 0 = stuff (wall), 1 and 2 = things


def _scene() -> tuple[torch.Tensor, torch.Tensor]:
    semantic = torch.zeros(2, 4, 4, dtype=torch.int64)
    instance = torch.zeros(2, 4, 4, dtype=torch.int64)
    semantic[0, :2, :2] = 1  # instance 7 in view 0 ...
    instance[0, :2, :2] = 7
    semantic[1, 2:, 2:] = 1  # ... and in view 1 (scene-level id)
    instance[1, 2:, 2:] = 7
    semantic[1, 2:, 2] = 2  # minority votes for class 2 inside instance 7
    semantic[0, 3, 3] = -1  # ignore pixel
    semantic[1, 0, 0] = 2  # thing pixel without an instance id
    return semantic, instance


def test_one_target_per_instance_over_all_views_and_per_stuff_class():
    semantic, instance = _scene()
    t = build_targets(semantic, instance, THINGS)
    assert t.labels.tolist() == [1, 0]  # things first: instance 7 with majority class 1; then stuff 0
    assert t.masks.shape == (2, 2, 4, 4)
    thing = t.masks[0]
    assert thing[0, :2, :2].all() and thing[1, 2:, 2:].all() and int(thing.sum()) == 8
    stuff = t.masks[1]
    assert not (stuff & thing).any()
    assert not t.valid[0, 3, 3] and not t.valid[1, 0, 0]  # ignore and instance-less thing pixels
    assert not (t.masks & ~t.valid).any()
    assert int(t.valid.sum()) == 2 * 16 - 2


def test_instance_with_stuff_majority_is_not_a_thing_target():
    semantic = torch.zeros(1, 2, 2, dtype=torch.int64)
    instance = torch.ones(1, 2, 2, dtype=torch.int64)
    t = build_targets(semantic, instance, THINGS)
    assert t.labels.tolist() == [0]
    assert t.masks.all()


def test_masked_views_remove_pixels_and_empty_targets():
    semantic, instance = _scene()
    semantic[1] = 0
    instance[1] = 0
    semantic[0] = 1
    instance[0] = 3  # view 0: only instance 3; view 1: only stuff
    t = build_targets(semantic, instance, THINGS, view_valid=torch.tensor([False, True]))
    assert t.labels.tolist() == [0]  # instance 3 is only visible in the masked view
    assert not t.valid[0].any() and t.valid[1].all()
    restricted = restrict_targets(t, torch.zeros(2, 4, 4, dtype=torch.bool))
    assert restricted.num_targets == 0 and restricted.masks.shape == (0, 2, 4, 4)


def test_all_ignore_gives_no_targets():
    t = build_targets(torch.full((2, 3, 3), -1), torch.zeros(2, 3, 3, dtype=torch.int64), THINGS)
    assert t.num_targets == 0 and t.masks.shape == (0, 2, 3, 3) and not t.valid.any()


def test_out_of_range_class_is_a_user_error():
    with pytest.raises(UserError, match="semantic labels"):
        build_targets(torch.full((1, 2, 2), 5), torch.zeros(1, 2, 2, dtype=torch.int64), THINGS)


def test_batch_targets_accepts_shared_and_per_sample_thing_lists():
    semantic, instance = _scene()
    batch = {"semantic": torch.stack([semantic, semantic]), "instance": torch.stack([instance, instance])}
    shared = build_batch_targets({**batch, "thing_classes": THINGS})
    per_sample = build_batch_targets({**batch, "thing_classes": torch.tensor([THINGS, [False] * 3])})
    assert [t.labels.tolist() for t in shared] == [[1, 0], [1, 0]]
    assert per_sample[1].labels.tolist() == [0, 1, 2]  # all stuff: one target per class present
    with pytest.raises(UserError, match="thing_classes"):
        build_batch_targets(batch)
