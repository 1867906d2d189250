"""Learning-rate schedule: linear warm-up, then multiplicative decay at fractions of training.

`factor(step)` multiplies each parameter group's base LR for the update with index `step`
(0-based):
- warm-up: `(step + 1) / warmup_steps` for `step < warmup_steps` (the first update is not at 0);
- then 1, multiplied by `decay_factor` once for every fraction `f` in `decay_at` with
  `step >= round(f * total_steps)` (`kind: step`), or a half cosine from 1 after warm-up down to
  `min_factor` at the last step (`kind: cosine`).
The paper (Appendix A) uses 3000 warm-up steps and decays between 30 % and 95 % of training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from pano3d.train.config import ScheduleConfig


@dataclass
class WarmupStepDecay:
    """Picklable LR multiplier; its fields are what `LambdaLR.state_dict()` saves."""

    warmup_steps: int
    decay_steps: tuple[int, ...]
    decay_factor: float

    @classmethod
    def from_config(cls, cfg: ScheduleConfig, total_steps: int) -> WarmupStepDecay:
        return cls(cfg.warmup_steps, tuple(round(f * total_steps) for f in cfg.decay_at), cfg.decay_factor)

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        decays = sum(1 for boundary in self.decay_steps if step >= boundary)
        return self.decay_factor**decays


@dataclass
class WarmupCosine:
    """Linear warm-up, then cosine from 1 to `min_factor` at `total_steps - 1`."""

    warmup_steps: int
    total_steps: int
    min_factor: float

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        span = max(1, self.total_steps - 1 - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / span)
        return self.min_factor + (1 - self.min_factor) * 0.5 * (1 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: ScheduleConfig, total_steps: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """A `LambdaLR` whose `last_epoch` is the number of optimiser steps taken."""
    if cfg.kind == "cosine":
        factor = WarmupCosine(cfg.warmup_steps, total_steps, cfg.min_factor)
    else:
        factor = WarmupStepDecay.from_config(cfg, total_steps)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
