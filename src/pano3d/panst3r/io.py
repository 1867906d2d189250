"""PanSt3R model folders (architecture "panst3r"): config.json + model.safetensors.

    model = load_panst3r("panst3r_v1/")      # written by `pano3d convert panst3r`

The folder is a pano3d model folder (`pano3d.backbones.io`); its config is a `PanSt3RConfig`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pano3d.backbones.io import load_backbone_folder, load_state_strict
from pano3d.config import from_dict
from pano3d.panst3r.config import PanSt3RConfig
from pano3d.panst3r.dinov2 import IMAGENET_MEAN, IMAGENET_STD
from pano3d.panst3r.model import ARCHITECTURE, PanSt3R


def load_panst3r(path: str | Path, device: str | torch.device = "cpu") -> PanSt3R:
    """Build a `PanSt3R` from a model folder (UserError for a malformed folder or mismatched keys)."""
    _, config_dict, state = load_backbone_folder(path, expected_architecture=ARCHITECTURE)
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    config = from_dict(PanSt3RConfig, config_dict, prefix="config")
    return build_panst3r(config, state, where=f"model folder {path}").to(device)


def build_panst3r(config: PanSt3RConfig, state: dict[str, torch.Tensor], where: str) -> PanSt3R:
    """A `PanSt3R` holding the tensors of `state` themselves (no copy; UserError on mismatched keys)."""
    with torch.device("meta"):
        model = PanSt3R(config)
    # the DINOv2 normalisation constants are non-persistent buffers: rebuilt, not read
    model.dino_encoder.mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    model.dino_encoder.std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    load_state_strict(model, state, where=where, assign=True)
    return model.eval()
