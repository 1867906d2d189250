"""A model by name or folder, whichever kind it is, and frames -> `Prediction` with it.

    model = load_model("pano3d-synth-small")        # or a Pano3D folder, or a folder written by
    prediction = predict_frames(model, frames, PredictOptions())   # `pano3d convert panst3r`

`pano3d predict`, `pano3d eval --model` and the Python API share these, so every verb takes the
same folders.
"""

from __future__ import annotations

from pathlib import Path

from pano3d.backbones.io import read_backbone_config
from pano3d.inference.predictor import Predictor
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


def predict_frames(model: Pano3D | PanSt3R, frames, options, predictor: Predictor | None = None):
    """frames (`InputFrames` or a list of (H, W, 3) uint8) -> `Prediction` with `predictor` (a
    `Predictor` of `model`, reused across calls) or a new one; any model kind."""
    return (predictor or Predictor(model, options)).predict(frames)


def predict_panst3r(model: PanSt3R, frames, options, method: str | None = None, seed: int = 0):
    """A converted PanSt3R's `Prediction` with its folder's post-processing or `method`
    ("standard_v1" | "standard_v2" | "qubo", the annealing seeded by `seed`)."""
    predictor = Predictor(model, options)
    predictor.runner.method = method or predictor.runner.method
    predictor.runner.seed = seed
    return predictor.predict(frames)
