"""The full Pano3D model: config and presets, the module, and model folders."""

from pano3d.model.config import PRESET_NAMES, Pano3DConfig, pano3d_preset
from pano3d.model.io import (
    available_model_names,
    read_provenance,
    resolve_model_path,
    save_pano3d,
)
from pano3d.model.pano3d import Pano3D, Pano3DOutput, build_backbone, load_pano3d

__all__ = [
    "PRESET_NAMES",
    "Pano3D",
    "Pano3DConfig",
    "Pano3DOutput",
    "available_model_names",
    "build_backbone",
    "load_pano3d",
    "pano3d_preset",
    "read_provenance",
    "resolve_model_path",
    "save_pano3d",
]
