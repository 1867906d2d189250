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


@dataclass(frozen=True)
class EvalShard:
    """This process's share of the validation items under `torchrun` (rank r of K takes items
    r, r + K, ...). Every rank gets the same number of items, ceil(n / K): the missing ones at the
    end repeat item 0 with weight 0, so any collective inside a task's evaluation step is met by
    every rank the same number of times and evaluation cannot deadlock."""

    rank: int = 0
    world_size: int = 1

    def items(self, num_items: int) -> list[tuple[int, float]]:
        """[(item index, weight 1 or 0)], the same length on every rank."""
        per_rank = -(-num_items // self.world_size)
        indices = (k * self.world_size + self.rank for k in range(per_rank))
        return [(i, 1.0) if i < num_items else (0, 0.0) for i in indices]


@dataclass
class EvalResult:
    """What `evaluate` returns for its shard: the weighted sum of each metric over its items and
    the summed weight; the trainer adds these over ranks and logs sums / count."""

    sums: dict[str, float] = field(default_factory=dict)
    count: float = 0.0

    def add(self, metrics: dict[str, float], weight: float = 1.0) -> None:
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + weight * float(value)
        self.count += weight


def combine_eval_results(results: list[EvalResult]) -> dict[str, float]:
    """Per-rank results -> metric means over all items (a metric missing on a rank counts 0 there)."""
    count = sum(r.count for r in results)
    keys = sorted({k for r in results for k in r.sums})
    return {k: sum(r.sums.get(k, 0.0) for r in results) / count for k in keys} if count else {}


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

    def evaluate(self, model: nn.Module, device: torch.device, shard: EvalShard) -> EvalResult:
        """Validation metrics of this rank's items (`shard.items(len(val set))`), called on every
        rank with the unwrapped model in eval mode under no_grad. It must not reduce across ranks
        itself (the trainer does); steps that may (a loss's all-reduce) run once per shard item."""

    def export(self, model: nn.Module, path: Path) -> Path | None:
        """Write the trained model to `path` (rank 0, unwrapped model), atomically; return the path
        actually written when it differs (e.g. a model folder), else None."""
