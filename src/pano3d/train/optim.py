"""Named parameter groups and the AdamW optimiser.

A task names its groups (e.g. `bridge`, `segmentation`, `geometry_decoder`) by listing parameter
names; `OptimConfig.groups` gives each name its LR and weight decay. Rules:
- frozen parameters (`requires_grad=False`, e.g. the frozen encoder) are left out entirely;
- biases, every other 1-D parameter (norm scales / shifts, LayerScale gammas), the weights of
  `nn.Embedding` modules and parameters with a dotted component in `optim.no_decay_names`
  (`pos_embed`, `cls_token`, `query_feat`, ...) get weight decay 0, as is usual for AdamW;
- trainable parameters that no group claims go to the group `default` (`optim.lr`,
  `optim.weight_decay`); a parameter claimed by two groups is an error.
Each named group becomes up to two AdamW groups, `<name>` and `<name>.no_decay`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import torch
from torch import nn

from pano3d.errors import UserError
from pano3d.train.config import GroupConfig, OptimConfig

DEFAULT_GROUP = "default"


@dataclass
class ParamGroupSpec:
    """A named set of parameters, by their names in `model.named_parameters()`."""

    name: str
    param_names: list[str] = field(default_factory=list)


def group_by_prefix(model: nn.Module, prefixes: dict[str, Iterable[str]]) -> list[ParamGroupSpec]:
    """Group parameters by module-name prefix, e.g. `{"segmentation": ["mask_decoder."]}`."""
    specs = []
    for group_name, group_prefixes in prefixes.items():
        group_prefixes = tuple(group_prefixes)
        names = [n for n, _ in model.named_parameters() if n.startswith(group_prefixes)]
        specs.append(ParamGroupSpec(group_name, names))
    return specs


def no_decay_parameter_names(model: nn.Module, no_decay_names: Iterable[str]) -> set[str]:
    """Names of parameters that must not be weight-decayed (biases, norms, embeddings, tokens)."""
    special = set(no_decay_names)
    names = set()
    for module_name, module in model.named_modules():
        for param_name, param in module.named_parameters(recurse=False):
            full = f"{module_name}.{param_name}" if module_name else param_name
            if param.ndim <= 1 or isinstance(module, nn.Embedding) or special & set(full.split(".")):
                names.add(full)
    return names


def build_param_groups(
    model: nn.Module, specs: list[ParamGroupSpec], cfg: OptimConfig
) -> list[dict]:
    """AdamW parameter-group dicts (each with a `name`), frozen parameters excluded."""
    params = dict(model.named_parameters())
    unknown_cfg = sorted(set(cfg.groups) - {s.name for s in specs} - {DEFAULT_GROUP})
    if unknown_cfg:
        allowed = ", ".join(sorted({s.name for s in specs} | {DEFAULT_GROUP}))
        raise UserError(
            f"config key 'optim.groups.{unknown_cfg[0]}': this task has no such group; allowed: {allowed}"
        )
    owner: dict[str, str] = {}
    for spec in specs:
        for name in spec.param_names:
            if name not in params:
                raise ValueError(f"parameter group {spec.name!r} names unknown parameter {name!r}")
            if name in owner and owner[name] != spec.name:
                raise ValueError(f"parameter {name!r} is in groups {owner[name]!r} and {spec.name!r}")
            owner[name] = spec.name
    no_decay = no_decay_parameter_names(model, cfg.no_decay_names)
    default = GroupConfig(lr=cfg.lr, weight_decay=cfg.weight_decay)
    buckets: dict[tuple[str, bool], list[str]] = {}
    for name, param in params.items():
        if not param.requires_grad:
            continue
        buckets.setdefault((owner.get(name, DEFAULT_GROUP), name in no_decay), []).append(name)
    groups = []
    for (group_name, is_no_decay), names in buckets.items():
        group_cfg = cfg.groups.get(group_name, default)
        groups.append(
            {
                "name": f"{group_name}.no_decay" if is_no_decay else group_name,
                "params": [params[n] for n in names],
                "param_names": names,
                "lr": group_cfg.lr,
                "weight_decay": 0.0 if is_no_decay else group_cfg.weight_decay,
            }
        )
    if not groups:
        raise UserError("the model has no trainable parameters (all are frozen); nothing to train")
    return groups


def build_optimizer(model: nn.Module, specs: list[ParamGroupSpec], cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW over `build_param_groups`; group order is deterministic (parameter order)."""
    groups = build_param_groups(model, specs, cfg)
    for group in groups:
        group.pop("param_names")
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas, eps=cfg.eps)


def parameters_of_group(model: nn.Module, specs: list[ParamGroupSpec], group: str) -> list[nn.Parameter]:
    """Trainable parameters of the named group ("" = all trainable), for gradient-norm logging."""
    params = dict(model.named_parameters())
    if not group:
        return [p for p in params.values() if p.requires_grad]
    for spec in specs:
        if spec.name == group:
            return [params[n] for n in spec.param_names if params[n].requires_grad]
    allowed = ", ".join(s.name for s in specs)
    raise UserError(f"config key 'log.grad_norms_group': no group {group!r}; allowed: {allowed} or ''")
