import pytest
import torch
from torch import nn

from pano3d.errors import UserError
from pano3d.train.config import GroupConfig, OptimConfig
from pano3d.train.optim import (
    ParamGroupSpec,
    build_optimizer,
    build_param_groups,
    group_by_prefix,
    no_decay_parameter_names,
    parameters_of_group,
)
from pano3d.train.toy_task import ToyConfig, ToyModel, ToyTask


class WithTokens(nn.Module):
    def __init__(self):
        super().__init__()
        self.proj = nn.Linear(4, 4)
        self.query_feat = nn.Parameter(torch.zeros(3, 4))
        self.conv = nn.Conv2d(2, 2, 3)


def groups_by_name(groups):
    return {g["name"]: g for g in groups}


def test_frozen_parameters_are_excluded():
    model = ToyModel(ToyConfig())
    specs = ToyTask(ToyConfig()).parameter_groups(model)
    groups = build_param_groups(model, specs, OptimConfig())
    names = {n for g in groups for n in g["param_names"]}
    assert "encoder.weight" not in names and "encoder.bias" not in names
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert names == trainable
    assert sum(len(g["params"]) for g in groups) == len(trainable)


def test_weight_decay_rules_and_group_lrs():
    model = ToyModel(ToyConfig())
    specs = ToyTask(ToyConfig()).parameter_groups(model)
    cfg = OptimConfig(groups={"segmentation": GroupConfig(lr=2e-4, weight_decay=0.05),
                              "geometry_decoder": GroupConfig(lr=1e-5, weight_decay=0.01)})
    groups = groups_by_name(build_param_groups(model, specs, cfg))
    assert groups["segmentation"]["param_names"] == ["semantic_head.weight"]
    assert groups["segmentation"]["weight_decay"] == 0.05 and groups["segmentation"]["lr"] == 2e-4
    assert groups["segmentation.no_decay"]["param_names"] == ["semantic_head.bias"]
    assert groups["segmentation.no_decay"]["weight_decay"] == 0.0
    assert groups["segmentation.no_decay"]["lr"] == 2e-4
    # LayerNorm scale / shift and biases: no decay; linear weights: decay
    assert set(groups["geometry_decoder.no_decay"]["param_names"]) == {
        "trunk.0.bias", "norm.weight", "norm.bias", "geometry_head.bias"}
    assert set(groups["geometry_decoder"]["param_names"]) == {"trunk.0.weight", "geometry_head.weight"}
    # embedding weight (2-D) gets no decay; a group without config uses optim.lr
    assert groups["bridge.no_decay"]["param_names"] == ["token_embed.weight"]
    assert "bridge" not in groups
    assert groups["bridge.no_decay"]["lr"] == cfg.lr


def test_named_tokens_get_no_decay_but_conv_weights_do():
    names = no_decay_parameter_names(WithTokens(), OptimConfig().no_decay_names)
    assert names == {"proj.bias", "query_feat", "conv.bias"}


def test_unclaimed_parameters_go_to_default_group():
    model = WithTokens()
    groups = groups_by_name(build_param_groups(model, [ParamGroupSpec("proj", ["proj.weight"])],
                                               OptimConfig(lr=3e-4, weight_decay=0.1)))
    assert groups["default"]["param_names"] == ["conv.weight"] and groups["default"]["weight_decay"] == 0.1
    assert set(groups["default.no_decay"]["param_names"]) == {"proj.bias", "query_feat", "conv.bias"}


def test_double_claim_and_unknown_group_are_errors():
    model = WithTokens()
    with pytest.raises(ValueError, match="proj.weight"):
        specs = [ParamGroupSpec("a", ["proj.weight"]), ParamGroupSpec("b", ["proj.weight"])]
        build_param_groups(model, specs, OptimConfig())
    with pytest.raises(UserError, match=r"optim.groups.segmentaton.*allowed: default, proj"):
        build_param_groups(model, [ParamGroupSpec("proj", ["proj.weight"])],
                           OptimConfig(groups={"segmentaton": GroupConfig()}))


def test_all_frozen_is_a_user_error():
    model = nn.Linear(2, 2).requires_grad_(False)
    with pytest.raises(UserError, match="no trainable parameters"):
        build_optimizer(model, [], OptimConfig())


def test_optimizer_keeps_group_names_and_prefix_grouping():
    model = ToyModel(ToyConfig())
    specs = group_by_prefix(model, {"heads": ["geometry_head.", "semantic_head."]})
    optimizer = build_optimizer(model, specs, OptimConfig())
    assert isinstance(optimizer, torch.optim.AdamW)
    assert [g["name"] for g in optimizer.param_groups][:2] == ["default.no_decay", "default"]
    assert len(parameters_of_group(model, specs, "heads")) == 4
    with pytest.raises(UserError, match="log.grad_norms_group"):
        parameters_of_group(model, specs, "nope")
