"""Pano3D model folders and shipped model names.

A Pano3D folder is a backbone folder (see `pano3d.backbones.io`) with architecture "pano3d":

    OUT/config.json        {"format": "pano3d-model", "version": 1, "architecture": "pano3d",
                            "config": <Pano3DConfig as a mapping>}
    OUT/model.safetensors  keys backbone.* and head.*

`Pano3D.from_pretrained` (= `pano3d.model.load_pano3d`) also accepts a backbone-only folder
(architecture "must3r" / "pi3"; the head is freshly initialised) and a shipped model name,
resolved to the package folder `pano3d/weights/<name>/`. This module reads and writes folders;
it does not import `Pano3D` (the model builds itself from `read_pano3d_folder`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from importlib import resources
from pathlib import Path

import torch
from torch import nn

from pano3d.backbones.io import (
    CONFIG_FILE,
    load_backbone_folder,
    load_state_strict,
    read_backbone_config,
    save_backbone_folder,
)
from pano3d.config import from_dict, to_dict
from pano3d.errors import UserError
from pano3d.heads.config import HeadConfig
from pano3d.model.config import ARCHITECTURE_OF_BACKBONE, BACKBONE_OF_ARCHITECTURE, Pano3DConfig

logger = logging.getLogger(__name__)

ARCHITECTURE = "pano3d"


def weights_dir() -> Path:
    """The package folder holding shipped models, one sub-folder per name."""
    return Path(str(resources.files("pano3d") / "weights"))


def available_model_names() -> list[str]:
    """Names of the shipped models (sub-folders of `weights_dir()` with a config.json)."""
    root = weights_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "config.json").is_file())


def resolve_model_path(path_or_name: str | Path) -> Path:
    """An existing folder as is, else a shipped model name -> its folder; else `UserError`."""
    path = Path(path_or_name)
    if path.exists():
        return path
    name = str(path_or_name)
    if name in available_model_names():
        return weights_dir() / name
    names = ", ".join(available_model_names()) or "none are installed"
    raise UserError(
        f"{name!r} is neither a model folder nor a known model name; available names: {names} "
        "(or give the path of a folder with config.json and model.safetensors)"
    )


# Below this many parameters a model is built on the CPU with its random init (~20 ns a parameter)
# rather than on the meta device, whose first use imports torch._dynamo (~3 s of CPU here). The
# global RNG is restored afterwards, so loading draws no random numbers either way.
META_BUILD_MIN_PARAMS = 100_000_000


def build_context(state: dict[str, torch.Tensor]) -> contextlib.AbstractContextManager:
    """Where to build a model whose weights `state` then overwrites: the meta device for large
    models, else the CPU under `torch.random.fork_rng` (the global RNG is left as it was)."""
    if sum(t.numel() for t in state.values()) >= META_BUILD_MIN_PARAMS:
        return torch.device("meta")
    return torch.random.fork_rng(devices=[])


def read_pano3d_folder(
    path_or_name: str | Path, head: HeadConfig | None = None
) -> tuple[Path, Pano3DConfig, dict[str, torch.Tensor], bool]:
    """A model folder or shipped name -> (folder, its `Pano3DConfig`, float32 state dict,
    backbone_only). A backbone-only folder gets `head` (default `HeadConfig()`, freshly
    initialised: a warning says so) and its state holds backbone keys only.

    Raises `UserError` for unknown names, malformed folders, corrupt weights or an architecture
    that is not a Pano3D model. `Pano3D.from_pretrained` builds the model from it.
    """
    path = resolve_model_path(path_or_name)
    architecture, config_dict, state = load_backbone_folder(path)
    # weights may be stored in half precision to keep folders small; the model computes in fp32
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    if architecture == ARCHITECTURE:
        return path, from_dict(Pano3DConfig, config_dict, prefix="config"), state, False
    if architecture in BACKBONE_OF_ARCHITECTURE:
        config = Pano3DConfig(
            backbone=BACKBONE_OF_ARCHITECTURE[architecture],
            backbone_config=config_dict,
            head=dataclasses.replace(head, class_names=list(head.class_names))
            if head is not None
            else HeadConfig(),
        )
        logger.warning(
            "%s holds only a %s backbone: the segmentation head is freshly initialised (untrained)",
            path,
            architecture,
        )
        return path, config, state, True
    allowed = ", ".join([ARCHITECTURE, *BACKBONE_OF_ARCHITECTURE])
    raise UserError(f"{path}: architecture {architecture!r} is not a Pano3D model; allowed: {allowed}")


def load_state_into(module: nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """Strict load (assigning tensors) into a module built by `build_context`; every parameter
    and buffer must come from the file (none left on the meta device)."""
    load_state_strict(module, state, where=f"model folder {path}", assign=True)
    left = [name for name, t in [*module.named_parameters(), *module.named_buffers()] if t.is_meta]
    if left:
        raise RuntimeError(f"loading {path} left tensors without values: {', '.join(left[:8])}")


def save_pano3d(
    model: nn.Module,
    path: str | Path,
    dtype: torch.dtype | None = None,
    provenance: dict | None = None,
) -> Path:
    """Write a Pano3D folder (`model`: a `Pano3D`) atomically (the folder appears whole or not at all).

    dtype: store floating-point weights in this dtype (e.g. torch.bfloat16 halves the folder;
    `load_pano3d` computes in float32 either way). provenance: see `save_backbone_folder`.
    """
    state = model.state_dict()
    if dtype is not None:
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    return save_backbone_folder(
        state, to_dict(model.config), path, architecture=ARCHITECTURE, provenance=provenance
    )


def read_provenance(path_or_name: str | Path) -> dict:
    """The "provenance" record of a model folder or shipped name ({} when it has none)."""
    path = resolve_model_path(path_or_name)
    read_backbone_config(path)  # validates the folder
    return dict(json.loads((path / CONFIG_FILE).read_text(encoding="utf-8")).get("provenance", {}))


def save_backbone_only(model: nn.Module, path: str | Path) -> Path:
    """Write only the backbone of a `Pano3D`, as a backbone folder ("must3r" / "pi3")."""
    architecture = ARCHITECTURE_OF_BACKBONE[model.config.backbone]
    return save_backbone_folder(model.backbone, model.config.backbone_config, path, architecture=architecture)
