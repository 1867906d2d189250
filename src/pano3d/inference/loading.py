"""A model by name or folder, whichever kind it is, and frames -> `Prediction` with it.

    model = load_model("pano3d-synth-small")        # or a Pano3D folder, or a folder written by
    prediction = predict_frames(model, frames, PredictOptions())   # `pano3d convert panst3r`

`pano3d predict`, `pano3d eval --model` and the Python API share these, so every verb takes the
same folders.
"""

from __future__ import annotations

from pathlib import Path

from pano3d.backbones.io import read_backbone_config
from pano3d.inference.panst3r import predict_panst3r
from pano3d.inference.predictor import Predictor, refined
from pano3d.model import Pano3D
from pano3d.model.io import resolve_model_path
from pano3d.panst3r.io import load_panst3r
from pano3d.panst3r.model import PanSt3R


def load_model(name: str | Path, device: str = "cpu") -> Pano3D | PanSt3R:
    """A `Pano3D`, or a `PanSt3R` for a folder written by `pano3d convert panst3r`."""
    path = resolve_model_path(str(name))
    if read_backbone_config(path)[0] == "panst3r":
        return load_panst3r(path, device=device)
    return Pano3D.from_pretrained(path, device=device)


def is_panst3r(model) -> bool:
    return isinstance(model, PanSt3R)


def predict_frames(model: Pano3D | PanSt3R, frames, options, predictor: Predictor | None = None):
    """frames (`InputFrames` or a list of (H, W, 3) uint8) -> `Prediction`: PanSt3R's inference for a
    `PanSt3R`, else `predictor` (a `Predictor` of `model`, reused across calls) or a new one; refined
    on image matches when `options.refine`."""
    if is_panst3r(model):
        return refined(predict_panst3r(model, frames, options), options, frames)
    return refined((predictor or Predictor(model, options)).predict(frames), options, frames)
