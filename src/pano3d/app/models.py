"""The models `pano3d app` offers and a small cache of loaded ones.

Models are named as for `pano3d predict --model`: a shipped name (`pano3d-synth-small`) or a model
folder (ours, or one written by `pano3d convert must3r | pi3 | panst3r`). They are loaded with
`pano3d.inference.loading.load_model`, the loader of `pano3d predict`.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

from pano3d.backbones.io import read_backbone_config
from pano3d.errors import UserError
from pano3d.inference.loading import load_model
from pano3d.model.io import available_model_names, resolve_model_path

KIND_NAMES = {"pano3d": "Pano3D", "panst3r": "PanSt3R", "must3r": "MUSt3R backbone", "pi3": "Pi3 backbone"}


def describe_model(name: str) -> str:
    """A label for the model picker, e.g. 'pano3d-synth-small (shipped Pano3D)'; UserError when
    `name` is neither a model folder nor a shipped name."""
    path = resolve_model_path(name)
    architecture = read_backbone_config(path)[0]
    kind = KIND_NAMES.get(architecture, architecture)
    shipped = name in available_model_names() and not Path(name).exists()
    return f"{name} ({'shipped ' if shipped else ''}{kind})"


def model_choices(models: list[str], models_dir: str | Path | None = None) -> list[tuple[str, str]]:
    """(label, name) for each of `models`, then every model folder directly inside `models_dir`
    (sub-folders with a config.json), without repeats."""
    names = list(models)
    if models_dir is not None:
        root = Path(models_dir)
        if not root.is_dir():
            raise UserError(f"--models-dir {root}: no such folder")
        names += sorted(str(p) for p in root.iterdir() if (p / "config.json").is_file())
    unique = list(dict.fromkeys(names))
    return [(describe_model(name), name) for name in unique]


class ModelCache:
    """Loaded models by (name, device), the `capacity` most recently used kept in memory."""

    def __init__(self, capacity: int = 2) -> None:
        self.capacity = capacity
        self._models: OrderedDict[tuple[str, str], object] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, name: str, device: str):
        key = (name, device)
        with self._lock:
            if key in self._models:
                self._models.move_to_end(key)
                return self._models[key]
            model = load_model(name, device)
            self._models[key] = model
            while len(self._models) > self.capacity:
                self._models.popitem(last=False)
            return model
