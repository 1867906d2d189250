"""Build the task that `task.name` means (the table `TASKS` and `task_class` live in `train.config`,
which checks `task.options` overrides against the task's config class)."""

from __future__ import annotations

from pano3d.config import from_dict
from pano3d.train.config import TASKS, TaskConfig, task_class
from pano3d.train.task import TrainingTask


def build_task(cfg: TaskConfig) -> TrainingTask:
    """Instantiate the task with its options validated (errors name `task.options.<key>`)."""
    cls = task_class(cfg.name)
    return cls(from_dict(cls.config_class, cfg.options, prefix="task.options"))


__all__ = ["TASKS", "build_task", "task_class"]
