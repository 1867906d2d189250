"""Online memory backbone (MUSt3R architecture): CroCo encoder, memory decoder, linear pointmap head."""

from pano3d.backbones.online.config import PRESET_NAMES, OnlineBackboneConfig, online_preset
from pano3d.backbones.online.memory import Memory
from pano3d.backbones.online.model import (
    OnlineBackbone,
    load_online_backbone,
    save_online_backbone,
    select_views,
)

__all__ = [
    "PRESET_NAMES",
    "Memory",
    "OnlineBackbone",
    "OnlineBackboneConfig",
    "load_online_backbone",
    "online_preset",
    "save_online_backbone",
    "select_views",
]
