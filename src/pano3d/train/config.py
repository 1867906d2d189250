"""`TrainConfig`: the typed recipe for `pano3d train` (one YAML file, `key=value` overrides).

The trainer is generic; everything task-specific (model size, losses, data) lives in
`task.options`, a mapping that the chosen task validates against its own dataclass
(`TrainingTask.config_class`), so errors there also name the key.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from pano3d.errors import UserError

TaskName = Literal["toy", "pano3d"]


@dataclass
class GroupConfig:
    """Learning rate / weight decay of one named parameter group (see `optim.py`)."""

    lr: float = 1e-4
    weight_decay: float = 0.0


@dataclass
class OptimConfig:
    lr: float = 1e-4  # parameters that no named group claims
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    grad_clip: float = 1.0  # max total gradient norm; 0 disables clipping
    # clip each named group's gradient norm on its own (so one group's large gradient does not
    # shrink every other group's step); False = one norm over all parameters
    clip_per_group: bool = False
    groups: dict[str, GroupConfig] = field(default_factory=dict)
    # parameters named like these (any dotted component) get no weight decay, like biases / norms
    no_decay_names: list[str] = field(
        default_factory=lambda: [
            "pos_embed", "cls_token", "mask_token", "register_tokens", "query_embed", "query_feat",
            "level_embed", "camera_token",
        ]
    )

    def validate(self) -> None:
        if self.lr <= 0:
            raise UserError(f"config key 'optim.lr': must be > 0, got {self.lr}")
        if self.grad_clip < 0:
            raise UserError(f"config key 'optim.grad_clip': must be >= 0 (0 disables), got {self.grad_clip}")
        for name, group in self.groups.items():
            if group.lr <= 0 or group.weight_decay < 0:
                raise UserError(f"config key 'optim.groups.{name}': needs lr > 0 and weight_decay >= 0")


@dataclass
class ScheduleConfig:
    """Linear warm-up, then (kind "step") the LR is multiplied by `decay_factor` at each fraction in
    `decay_at`, or (kind "cosine") it follows a half cosine down to `min_factor` at the last step."""

    warmup_steps: int = 3000
    decay_at: list[float] = field(default_factory=lambda: [0.3, 0.5, 0.7, 0.9, 0.95])
    decay_factor: float = 0.5
    kind: Literal["step", "cosine"] = "step"
    min_factor: float = 0.01

    def validate(self) -> None:
        if self.warmup_steps < 0:
            raise UserError(f"config key 'schedule.warmup_steps': must be >= 0, got {self.warmup_steps}")
        if any(not 0.0 < f <= 1.0 for f in self.decay_at) or list(self.decay_at) != sorted(self.decay_at):
            raise UserError(
                f"config key 'schedule.decay_at': needs increasing fractions in (0, 1], got {self.decay_at}"
            )
        if self.kind not in ("step", "cosine"):
            raise UserError(f"config key 'schedule.kind': step or cosine, got {self.kind!r}")
        if not 0.0 <= self.min_factor <= 1.0:
            raise UserError(f"config key 'schedule.min_factor': must be in [0, 1], got {self.min_factor}")
        if not 0.0 < self.decay_factor <= 1.0:
            raise UserError(f"config key 'schedule.decay_factor': must be in (0, 1], got {self.decay_factor}")


@dataclass
class DataConfig:
    batch_size: int = 1  # per process; the global batch is batch_size × world size
    num_workers: int = 0
    shuffle: bool = True

    def validate(self) -> None:
        if self.batch_size < 1:
            raise UserError(f"config key 'data.batch_size': must be >= 1, got {self.batch_size}")
        if self.num_workers < 0:
            raise UserError(f"config key 'data.num_workers': must be >= 0, got {self.num_workers}")


@dataclass
class CheckpointConfig:
    every: int = 1000  # steps; 0 = only the final checkpoint
    keep_last: int = 3

    def validate(self) -> None:
        if self.every < 0 or self.keep_last < 1:
            raise UserError("config key 'checkpoint': needs every >= 0 and keep_last >= 1")


@dataclass
class LogConfig:
    every: int = 10  # steps between JSONL / TensorBoard records
    grad_norms_every: int = 0  # steps between per-loss gradient-norm records; 0 disables
    grad_norms_group: str = ""  # parameter group whose gradients are measured ("" = all trainable)
    tensorboard: bool = True  # used only when the `tensorboard` package is installed
    progress: bool = True  # tqdm bar on rank 0

    def validate(self) -> None:
        if self.every < 1 or self.grad_norms_every < 0:
            raise UserError("config key 'log': needs every >= 1 and grad_norms_every >= 0")


@dataclass
class TaskConfig:
    name: TaskName = "toy"
    options: dict[str, Any] = field(default_factory=dict)  # validated by the task's own config class
    # `key=value` overrides of task.options.* are checked against the task's config class
    OVERRIDE_TYPES: ClassVar[dict] = {"options": lambda data: _options_class(data.get("name", "toy"))}


def _options_class(task_name: str) -> type:
    return task_class(task_name).config_class


# task name -> (module, class), imported lazily; "pano3d" is the Pano3D task (model + losses + data)
TASKS: dict[str, tuple[str, str]] = {
    "toy": ("pano3d.train.toy_task", "ToyTask"),
    "pano3d": ("pano3d.train.pano3d_task", "Pano3DTask"),
}


def task_class(name: str) -> type:
    """The task class `task.name` means (its module is imported on first use)."""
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


@dataclass
class TrainConfig:
    run_dir: Path = Path("runs/default")
    steps: int = 1000
    seed: int = 0
    device: str = "auto"  # "auto" (cuda if available), "cpu", "cuda", "cuda:1"
    precision: Literal["auto", "bf16", "fp32"] = "auto"  # auto = bf16 where measured faster
    deterministic: bool = False  # torch.use_deterministic_algorithms(True) + fixed threads
    threads: int = 0  # torch intra-op threads per process; 0 = leave torch's default
    init_weights: Path | None = None  # safetensors file loaded into the model before step 0
    eval_every: int = 0  # steps between task.evaluate calls; 0 = only at the end
    export_path: Path | None = None  # default: run_dir/model.safetensors
    # DDP: set when some trainable parameters get no gradient in a step (e.g. a head left out)
    find_unused_parameters: bool = False
    # a step with a non-finite loss or gradient: "stop" raises NonFiniteError (the last checkpoint
    # stays the last finite model); "skip" drops that update (no optimiser step, the batch counts as
    # used) and logs it, and stops anyway after `nonfinite_max_skips` skipped steps in a row
    nonfinite: Literal["stop", "skip"] = "stop"
    nonfinite_max_skips: int = 10
    task: TaskConfig = field(default_factory=TaskConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    data: DataConfig = field(default_factory=DataConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)

    def validate(self) -> None:
        if self.steps < 1:
            raise UserError(f"config key 'steps': must be >= 1, got {self.steps}")
        if self.nonfinite_max_skips < 1:
            raise UserError(f"config key 'nonfinite_max_skips': must be >= 1, got {self.nonfinite_max_skips}")
        if self.eval_every < 0 or self.threads < 0:
            raise UserError("config keys 'eval_every' and 'threads' must be >= 0")
        if self.device != "auto" and self.device != "cpu" and not self.device.startswith("cuda"):
            raise UserError(f"config key 'device': {self.device!r}; allowed: auto, cpu, cuda, cuda:<index>")
