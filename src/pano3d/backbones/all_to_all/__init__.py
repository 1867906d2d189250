"""All-to-all reconstruction backbone (Pi3 architecture): every frame attends to every other frame."""

from pano3d.backbones.all_to_all.config import PRESETS, AllToAllBackboneConfig, all_to_all_preset
from pano3d.backbones.all_to_all.loading import count_parameters_on_meta, load_all_to_all_backbone
from pano3d.backbones.all_to_all.model import AllToAllBackbone

__all__ = [
    "PRESETS",
    "AllToAllBackbone",
    "AllToAllBackboneConfig",
    "all_to_all_preset",
    "count_parameters_on_meta",
    "load_all_to_all_backbone",
]
