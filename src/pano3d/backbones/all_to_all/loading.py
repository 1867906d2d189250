"""Build an all-to-all backbone from a pano3d model folder (`config.json` + `model.safetensors`).

The module is built on the `meta` device and the file's tensors are assigned to it, so loading the
official-size model holds its weights in memory once, not twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from pano3d.backbones.all_to_all.config import AllToAllBackboneConfig
from pano3d.backbones.all_to_all.model import AllToAllBackbone
from pano3d.backbones.io import check_state_shapes, load_backbone_folder
from pano3d.config import from_dict

ARCHITECTURE = "pi3"


def expected_shapes(config: AllToAllBackboneConfig) -> dict[str, tuple[int, ...]]:
    """State-dict key -> shape for `config`, computed on the meta device (nothing allocated)."""
    with torch.device("meta"):
        model = AllToAllBackbone(config)
    return {name: tuple(t.shape) for name, t in model.state_dict().items()}


def check_state_dict(
    state: Mapping[str, torch.Tensor], config: AllToAllBackboneConfig, where: str, limit: int = 8
) -> None:
    """Raise `UserError` naming missing, unknown and wrongly shaped keys of `state` for `config`."""
    check_state_shapes(expected_shapes(config), state, where, "the Pi3 architecture", limit)


def build_from_state_dict(
    config: AllToAllBackboneConfig,
    state: Mapping[str, torch.Tensor],
    where: str,
    dtype: torch.dtype | None = torch.float32,
) -> AllToAllBackbone:
    """A model whose parameters are `state`'s tensors (checked first), cast to `dtype` unless None."""
    check_state_dict(state, config, where)
    with torch.device("meta"):
        model = AllToAllBackbone(config)
    model.load_state_dict(dict(state), strict=True, assign=True)
    if dtype is not None:
        model.to(dtype)
    return model


def load_all_to_all_backbone(
    path: str | Path, device: str | torch.device = "cpu", dtype: torch.dtype | None = torch.float32
) -> AllToAllBackbone:
    """Read a model folder written by `convert_pi3` (or `save_backbone_folder(..., "pi3")`) -> eval model."""
    _, config_dict, state = load_backbone_folder(path, device=device, expected_architecture=ARCHITECTURE)
    config = from_dict(AllToAllBackboneConfig, config_dict, prefix="config")
    model = build_from_state_dict(config, state, where=str(Path(path) / "model.safetensors"), dtype=dtype)
    return model.eval()


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def count_parameters_on_meta(config: AllToAllBackboneConfig) -> int:
    """Parameter count of `AllToAllBackbone(config)` without allocating any weights."""
    with torch.device("meta"):
        return count_parameters(AllToAllBackbone(config))
