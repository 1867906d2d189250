"""Generic trainer: AdamW with named parameter groups, warm-up + step-decay schedule, clipping,
bf16 autocast, atomic checkpoints with exact resume, torchrun / DDP, JSONL + TensorBoard logs.

    from pano3d.train import Trainer, TrainConfig
    Trainer(cfg).fit()                 # cfg.task names the task (see pano3d.train.tasks)

See docs/training.md.
"""

from pano3d.train.checkpoint import TrainState, latest_checkpoint, load_checkpoint, save_checkpoint
from pano3d.train.config import TrainConfig
from pano3d.train.grad_norms import per_loss_grad_norms
from pano3d.train.optim import ParamGroupSpec, build_optimizer, build_param_groups, group_by_prefix
from pano3d.train.schedule import WarmupStepDecay, build_scheduler
from pano3d.train.task import StepOutput, TrainingTask
from pano3d.train.trainer import Trainer, TrainResult

__all__ = [
    "ParamGroupSpec", "StepOutput", "TrainConfig", "TrainResult", "TrainState", "Trainer", "TrainingTask",
    "WarmupStepDecay", "build_optimizer", "build_param_groups", "build_scheduler", "group_by_prefix",
    "latest_checkpoint", "load_checkpoint", "per_loss_grad_norms", "save_checkpoint",
]
