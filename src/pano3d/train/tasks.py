"""Which task class `task.name` means: an explicit table, imported lazily."""

from __future__ import annotations

import importlib

from pano3d.config import from_dict
from pano3d.errors import UserError
from pano3d.train.config import TaskConfig
from pano3d.train.task import TrainingTask

# task name -> (module, class); "pano3d" is the Pano3D task (model + losses + procedural data)
TASKS: dict[str, tuple[str, str]] = {
    "toy": ("pano3d.train.toy_task", "ToyTask"),
    "pano3d": ("pano3d.train.pano3d_task", "Pano3DTask"),
}


def task_class(name: str) -> type:
    if name not in TASKS:
        allowed = ", ".join(repr(n) for n in TASKS)
        raise UserError(f"config key 'task.name': {name!r} is not allowed; allowed values: {allowed}")
    module_name, class_name = TASKS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise UserError(f"task {name!r} is not available in this version (no {module_name})") from None
    return getattr(module, class_name)


def build_task(cfg: TaskConfig) -> TrainingTask:
    """Instantiate the task with its options validated (errors name `task.options.<key>`)."""
    cls = task_class(cfg.name)
    return cls(from_dict(cls.config_class, cfg.options, prefix="task.options"))
