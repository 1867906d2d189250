"""The interface a training task implements; the trainer (`trainer.py`) is generic over it.

A task owns everything specific to a model: its config (validated from `task.options`), the
model, its parameter groups, the datasets, batching, the loss of one step, evaluation and the
final export. The trainer owns the loop: devices, DDP, precision, optimiser, schedule, clipping,
checkpoints, resume, logging.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import torch
from torch import nn
from torch.utils.data import Dataset

from pano3d.train.optim import ParamGroupSpec

Split = Literal["train", "val"]


@dataclass
class StepOutput:
    """What `training_step` returns.

    loss: the scalar to minimise (already weighted and summed).
    metrics: python floats to log (averaged over ranks before logging).
    losses: the named, weighted scalar terms of `loss`, still attached to the graph; used for
      per-loss gradient norms (`log.grad_norms_every`) and logged as `loss/<name>`.
    """

    loss: torch.Tensor
    metrics: dict[str, float] = field(default_factory=dict)
    losses: dict[str, torch.Tensor] = field(default_factory=dict)


@runtime_checkable
class TrainingTask(Protocol):
    """Constructed as `TaskClass(options)`, `options` an instance of `TaskClass.config_class`
    (the dataclass that `task.options` is validated against); see `tasks.build_task`."""

    config_class: type
    config: Any

    def build_model(self) -> nn.Module:
        """A fresh model on CPU; the trainer moves it to the device and wraps it in DDP."""

    def parameter_groups(self, model: nn.Module) -> list[ParamGroupSpec]:
        """Named groups (LR / weight decay from `optim.groups.<name>`); frozen params are skipped."""

    def build_dataset(self, split: Split) -> Dataset:
        """A map-style dataset; `__getitem__` must be deterministic for exact resume."""

    def collate(self, samples: list[Any]) -> Any:
        """Samples -> one batch (tensors anywhere inside dicts / lists are moved to the device)."""

    def training_step(self, model: nn.Module, batch: Any, step: int) -> StepOutput:
        """Forward one batch (call `model(...)`, which may be DDP-wrapped) and return the loss."""

    def evaluate(self, model: nn.Module, device: torch.device) -> dict[str, float]:
        """Validation metrics (called on rank 0 only, with the unwrapped model in eval mode)."""

    def export(self, model: nn.Module, path: Path) -> Path | None:
        """Write the trained model to `path` (rank 0, unwrapped model), atomically; return the path
        actually written when it differs (e.g. a model folder), else None."""
