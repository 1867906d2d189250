"""Atomic training checkpoints that resume a run exactly.

Layout: `run_dir/checkpoints/step-00001000/` with
- `model.safetensors`: the model weights (`safetensors.torch.save_model`, tied weights allowed);
- `state.pt`: `torch.save` of plain containers and tensors only, read back with
  `torch.load(weights_only=True)`: step, data position (epoch, batch index within the epoch),
  optimiser and scheduler state dicts, the RNG states of every rank (python, numpy, torch CPU,
  CUDA), world size, per-process batch size and the config used.
Each folder is written next to its final name and renamed into place (`atomic_dir`), so a kill at
any moment leaves only complete checkpoints. Only the newest `keep_last` are kept.
"""

from __future__ import annotations

import pickle
import random
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.torch
import torch

from pano3d.errors import UserError
from pano3d.utils.atomic import atomic_dir

CHECKPOINT_DIR = "checkpoints"
_NAME = re.compile(r"^step-(\d{8,})$")


@dataclass
class TrainState:
    """Where training stands: `step` updates done; the next batch is `batch_in_epoch` of `epoch`."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0


def capture_rng_state() -> dict[str, Any]:
    """This process's RNG states as weights_only-loadable values."""
    version, mt_state, gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "python": [version, list(mt_state), gauss],
        "numpy": {
            "name": np_name, "keys": torch.from_numpy(np_keys.astype(np.int64)), "pos": int(np_pos),
            "has_gauss": int(np_has_gauss), "cached_gaussian": float(np_gauss),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    version, mt_state, gauss = state["python"]
    random.setstate((version, tuple(mt_state), gauss))
    np_state = state["numpy"]
    np.random.set_state(
        (np_state["name"], np_state["keys"].numpy().astype(np.uint32), np_state["pos"],
         np_state["has_gauss"], np_state["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def checkpoint_dirs(run_dir: str | Path) -> list[Path]:
    """Complete checkpoints of a run, oldest first."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name)) and p.is_dir()]
    return [p for _, p in sorted(found)]


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    found = checkpoint_dirs(run_dir)
    return found[-1] if found else None


def save_checkpoint(
    run_dir: str | Path,
    model: torch.nn.Module,
    state: TrainState,
    extra: dict[str, Any],
    keep_last: int,
) -> Path:
    """Write `run_dir/checkpoints/step-<step>/` atomically and prune to the newest `keep_last`.

    extra: the rest of `state.pt` (optimizer, scheduler, rng, world_size, batch_size, config).
    """
    path = Path(run_dir) / CHECKPOINT_DIR / f"step-{state.step:08d}"
    payload = {"step": state.step, "epoch": state.epoch, "batch_in_epoch": state.batch_in_epoch, **extra}
    with atomic_dir(path) as tmp:
        safetensors.torch.save_model(model, str(tmp / "model.safetensors"))
        torch.save(payload, tmp / "state.pt")
    for old in checkpoint_dirs(run_dir)[:-keep_last]:
        shutil.rmtree(old, ignore_errors=True)
    return path


def load_checkpoint(path: str | Path, model: torch.nn.Module) -> tuple[TrainState, dict[str, Any]]:
    """Load weights into `model`; return the train state and the rest of `state.pt`."""
    path = Path(path)
    weights, state_file = path / "model.safetensors", path / "state.pt"
    if not weights.is_file() or not state_file.is_file():
        raise UserError(f"checkpoint {path} is incomplete (needs model.safetensors and state.pt)")
    try:
        missing, unexpected = safetensors.torch.load_model(model, str(weights), strict=False)
    except (OSError, RuntimeError, ValueError, safetensors.SafetensorError) as exc:  # truncated / corrupt
        raise UserError(
            f"checkpoint {weights} cannot be loaded ({type(exc).__name__}: {exc}); it is corrupt or from "
            f"another config: delete {path} to resume from the previous checkpoint"
        ) from None
    if missing or unexpected:
        raise UserError(
            f"checkpoint {weights} does not fit this model: missing {sorted(missing)[:5]}, "
            f"unexpected {sorted(unexpected)[:5]}; was it written with another config?"
        )
    try:  # weights_only: a pickle holding anything but tensors and plain data is refused, never run
        payload = torch.load(state_file, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise UserError(
            f"refusing to load {state_file}: it holds objects other than tensors and plain data "
            f"({str(exc).splitlines()[0][:200]}); was it written by pano3d?"
        ) from None
    except (OSError, RuntimeError, EOFError, ValueError) as exc:
        raise UserError(
            f"checkpoint {state_file} is corrupt ({type(exc).__name__}); delete {path} to resume from "
            "the previous checkpoint"
        ) from None
    state = TrainState(payload.pop("step"), payload.pop("epoch"), payload.pop("batch_in_epoch"))
    return state, payload


def load_weights(path: str | Path, model: torch.nn.Module) -> None:
    """Initialise `model` from a safetensors file (e.g. a stage-1 export); names must match."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"config key 'init_weights': file not found: {path}")
    try:
        missing, unexpected = safetensors.torch.load_model(model, str(path), strict=False)
    except (OSError, RuntimeError, ValueError, safetensors.SafetensorError) as exc:
        raise UserError(
            f"init_weights {path} cannot be loaded ({type(exc).__name__}: {exc}); is it a safetensors file "
            "written for this model?"
        ) from None
    if unexpected:
        raise UserError(f"init_weights {path}: unexpected tensors {sorted(unexpected)[:5]} for this model")
    if missing:
        import warnings

        warnings.warn(f"init_weights {path}: {len(missing)} tensors not in the file keep their init "
                      f"(e.g. {sorted(missing)[:3]})", stacklevel=2)
