"""Model folders for backbones: `config.json` + `model.safetensors`, written atomically.

Layout (the Hugging Face convention, readable without pano3d)::

    OUT/config.json        {"format": "pano3d-model", "version": 1,
                            "architecture": "must3r" | "pi3" | ..., "config": {...}}
    OUT/model.safetensors  the state dict, tensors only (no pickle)

`save_backbone_folder` / `load_backbone_folder` are architecture-agnostic: the caller turns the
`config` dict back into its own typed dataclass with `pano3d.config.from_dict`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from pano3d.config import to_dict
from pano3d.errors import UserError
from pano3d.utils.atomic import atomic_dir
from pano3d.utils.files import read_json

MODEL_FORMAT = "pano3d-model"
MODEL_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


def _tensors_for_saving(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached, contiguous CPU tensors; tensors sharing storage are cloned (safetensors refuses them)."""
    out: dict[str, torch.Tensor] = {}
    seen: set[tuple[int, int]] = set()
    for name, tensor in state.items():
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"state entry {name!r} is a {type(tensor).__name__}, not a tensor")
        t = tensor.detach().to("cpu").contiguous()
        key = (t.untyped_storage().data_ptr(), t.untyped_storage().nbytes())
        if t.numel() and key in seen:
            t = t.clone()
        seen.add(key)
        out[name] = t
    return out


def save_backbone_folder(
    model: nn.Module | Mapping[str, torch.Tensor],
    config: Any,
    path: str | Path,
    architecture: str,
    provenance: Mapping[str, Any] | None = None,
) -> Path:
    """Write `path/config.json` and `path/model.safetensors` atomically (the folder appears whole).

    model:        a module (its `state_dict()` is saved) or a state dict.
    config:       a dataclass config or a JSON-compatible dict.
    architecture: short name stored in config.json, e.g. "must3r" or "pi3".
    provenance:   optional JSON-compatible record of how the weights were made (recipe, data seeds,
                  commit, measured metrics), stored as config.json's "provenance"; loaders ignore it.
    Returns the folder path.
    """
    from safetensors.torch import save_file

    path = Path(path)
    state = model.state_dict() if isinstance(model, nn.Module) else model
    config_dict = to_dict(config) if dataclasses.is_dataclass(config) else dict(config)
    header = {
        "format": MODEL_FORMAT,
        "version": MODEL_FORMAT_VERSION,
        "architecture": str(architecture),
        "config": config_dict,
    }
    if provenance:
        header["provenance"] = dict(provenance)
    text = json.dumps(header, indent=2) + "\n"
    tensors = _tensors_for_saving(state)
    with atomic_dir(path) as tmp:
        (tmp / CONFIG_FILE).write_text(text, encoding="utf-8")
        save_file(tensors, str(tmp / WEIGHTS_FILE), metadata={"format": "pt", "architecture": architecture})
        # temporary folders are created private (0700); a model folder is ordinary shared data
        for file in (CONFIG_FILE, WEIGHTS_FILE):
            os.chmod(tmp / file, 0o644)
        os.chmod(tmp, 0o755)
    return path


def _file_in(folder: Path, name: str, hint: str = "") -> Path:
    """`folder / name`, which must be a file (else a `UserError` ending in `hint`)."""
    file = folder / name
    if not file.is_file():
        raise UserError(f"model folder {folder} has no {name}{hint}")
    return file


def read_backbone_config(path: str | Path) -> tuple[str, dict[str, Any]]:
    """Read and validate `path/config.json` only -> (architecture, config dict)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"model folder not found: {path}")
    if not path.is_dir():
        raise UserError(
            f"{path} is not a model folder; expected a folder with {CONFIG_FILE} and {WEIGHTS_FILE} "
            "(convert official checkpoints with 'pano3d convert')"
        )
    config_path = _file_in(path, CONFIG_FILE, "; is it a pano3d model folder?")
    header = read_json(config_path)
    if not isinstance(header, dict) or header.get("format") != MODEL_FORMAT:
        raise UserError(
            f"{config_path}: 'format' must be {MODEL_FORMAT!r}; this is not a pano3d model folder"
        )
    version = header.get("version")
    if version != MODEL_FORMAT_VERSION:
        raise UserError(
            f"{config_path}: model folder version {version!r} is not supported "
            f"(this pano3d reads version {MODEL_FORMAT_VERSION}); re-convert or upgrade pano3d"
        )
    architecture = header.get("architecture")
    if not isinstance(architecture, str) or not architecture:
        raise UserError(f"{config_path}: key 'architecture' must be a non-empty string")
    config = header.get("config")
    if not isinstance(config, dict):
        raise UserError(f"{config_path}: key 'config' must be a mapping")
    return architecture, config


def load_backbone_folder(
    path: str | Path, device: str | torch.device = "cpu", expected_architecture: str | None = None
) -> tuple[str, dict[str, Any], dict[str, torch.Tensor]]:
    """Read a model folder -> (architecture, config dict, state dict).

    Raises `UserError` for a missing / malformed folder, a wrong architecture (when
    `expected_architecture` is given) or an unreadable weights file.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    architecture, config = read_backbone_config(path)
    if expected_architecture is not None and architecture != expected_architecture:
        raise UserError(
            f"model folder {path} holds a {architecture!r} backbone, but a {expected_architecture!r} "
            "backbone is needed here"
        )
    weights_path = _file_in(path, WEIGHTS_FILE)
    try:
        state = load_file(str(weights_path), device=str(device))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"cannot read weights {weights_path}: {exc}") from None
    return architecture, config, state


def describe_key_mismatch(missing: list[str], unexpected: list[str], where: str, limit: int = 12) -> str:
    """One-line message listing missing / unexpected state-dict keys (used by the loaders)."""

    def fmt(keys: list[str]) -> str:
        shown = ", ".join(keys[:limit])
        return shown + (f", ... ({len(keys) - limit} more)" if len(keys) > limit else "")

    parts = []
    if missing:
        parts.append(f"missing keys: {fmt(sorted(missing))}")
    if unexpected:
        parts.append(f"unexpected keys: {fmt(sorted(unexpected))}")
    return f"{where}: weights do not match the architecture; " + "; ".join(parts)


def check_state_shapes(
    expected: Mapping[str, tuple[int, ...]],
    state: Mapping[str, torch.Tensor],
    where: str,
    architecture: str = "the architecture",
    limit: int = 8,
) -> None:
    """Raise one `UserError` naming the missing, unexpected and wrongly shaped keys of `state`
    against `expected` (key -> shape)."""
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        raise UserError(describe_key_mismatch(missing, unexpected, where))
    wrong = [
        f"{k} {tuple(state[k].shape)} vs {tuple(shape)}"
        for k, shape in expected.items()
        if tuple(state[k].shape) != tuple(shape)
    ]
    if wrong:
        more = f"; ... ({len(wrong) - limit} more)" if len(wrong) > limit else ""
        shown = "; ".join(wrong[:limit]) + more
        raise UserError(f"{where}: weight shapes do not match {architecture} (file vs model): {shown}")


def load_state_strict(
    module: nn.Module, state: Mapping[str, torch.Tensor], where: str, assign: bool = False
) -> None:
    """`module.load_state_dict(state, strict=True)`, with key / shape mismatches as one `UserError`.

    assign=True adopts the given tensors (use it for a module built on the meta device)."""
    check_state_shapes({k: tuple(v.shape) for k, v in module.state_dict().items()}, state, where)
    module.load_state_dict(state, strict=True, assign=assign)
