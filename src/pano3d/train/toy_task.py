"""A small regression task that exercises every part of the trainer (tests, smoke runs).

Inputs: seeded Gaussian vectors plus a token id; targets: a fixed random linear map of the
inputs ("geometry") and a class label ("semantic"). The model has a frozen encoder, a shared
trunk with a LayerNorm, an embedding, dropout and two heads, so parameter groups, weight-decay
rules, frozen parameters, RNG restore and per-loss gradient norms all have something to act on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import safetensors.torch
import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.data import Dataset

from pano3d.config import save_config
from pano3d.errors import UserError
from pano3d.train.optim import ParamGroupSpec, group_by_prefix
from pano3d.train.task import EvalResult, EvalShard, Split, StepOutput
from pano3d.utils.atomic import atomic_path


@dataclass
class ToyConfig:
    num_samples: int = 64
    val_samples: int = 16
    in_dim: int = 8
    hidden: int = 16
    num_tokens: int = 4
    num_classes: int = 3
    dropout: float = 0.0
    data_seed: int = 1234
    semantic_weight: float = 1.0
    step_sleep_s: float = 0.0  # test aid: slows each step so a kill can land mid-run; no effect on maths

    def validate(self) -> None:
        if min(self.num_samples, self.val_samples, self.in_dim, self.hidden, self.num_tokens) < 1:
            raise UserError("config key 'task.options': sizes must be >= 1")
        if self.num_classes < 2 or not 0.0 <= self.dropout < 1.0:
            raise UserError("config key 'task.options': needs num_classes >= 2 and 0 <= dropout < 1")


class ToyDataset(Dataset):
    """Deterministic samples: {"x": (in_dim,), "token": int64 (), "y": (2,), "label": int64 ()}."""

    def __init__(self, cfg: ToyConfig, split: Split) -> None:
        size = cfg.num_samples if split == "train" else cfg.val_samples
        generator = torch.Generator().manual_seed(cfg.data_seed)
        mapping = torch.randn(cfg.in_dim, 2, generator=generator)  # same map for both splits
        generator.manual_seed(cfg.data_seed + (0 if split == "train" else 1))
        self.x = torch.randn(size, cfg.in_dim, generator=generator)
        self.token = torch.randint(0, cfg.num_tokens, (size,), generator=generator)
        self.y = self.x @ mapping + 0.1 * self.token[:, None].float()
        self.label = (self.x[:, 0] > 0).long() + (self.x[:, 1] > 0).long()
        self.label = self.label.clamp(max=cfg.num_classes - 1)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {
            "x": self.x[index], "token": self.token[index], "y": self.y[index], "label": self.label[index]
        }


class ToyModel(nn.Module):
    def __init__(self, cfg: ToyConfig) -> None:
        super().__init__()
        self.encoder = nn.Linear(cfg.in_dim, cfg.hidden)
        self.encoder.requires_grad_(False)  # like the frozen image encoder
        self.token_embed = nn.Embedding(cfg.num_tokens, cfg.hidden)
        self.trunk = nn.Sequential(nn.Linear(cfg.hidden, cfg.hidden), nn.GELU(), nn.Dropout(cfg.dropout))
        self.norm = nn.LayerNorm(cfg.hidden)
        self.geometry_head = nn.Linear(cfg.hidden, 2)
        self.semantic_head = nn.Linear(cfg.hidden, cfg.num_classes)

    def forward(self, x: torch.Tensor, token: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (B, in_dim), token: (B,) -> geometry (B, 2), class logits (B, num_classes)."""
        features = self.norm(self.trunk(self.encoder(x) + self.token_embed(token)))
        return self.geometry_head(features), self.semantic_head(features)


class ToyTask:
    config_class = ToyConfig

    def __init__(self, config: ToyConfig) -> None:
        self.config = config

    def build_model(self) -> nn.Module:
        return ToyModel(self.config)

    def parameter_groups(self, model: nn.Module) -> list[ParamGroupSpec]:
        return group_by_prefix(
            model,
            {"bridge": ["token_embed."], "geometry_decoder": ["trunk.", "norm.", "geometry_head."],
             "segmentation": ["semantic_head."]},
        )

    def build_dataset(self, split: Split) -> Dataset:
        return ToyDataset(self.config, split)

    def collate(self, samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        return {key: torch.stack([s[key] for s in samples]) for key in samples[0]}

    def training_step(self, model: nn.Module, batch: dict[str, torch.Tensor], step: int) -> StepOutput:
        if self.config.step_sleep_s:
            time.sleep(self.config.step_sleep_s)
        geometry, logits = model(batch["x"], batch["token"])
        losses = {
            "geometry": F.mse_loss(geometry.float(), batch["y"]),
            "semantic": self.config.semantic_weight * F.cross_entropy(logits.float(), batch["label"]),
        }
        loss = losses["geometry"] + losses["semantic"]
        accuracy = (logits.argmax(-1) == batch["label"]).float().mean()
        return StepOutput(loss, {"accuracy": float(accuracy)}, losses)

    def evaluate(self, model: nn.Module, device: torch.device, shard: EvalShard) -> EvalResult:
        dataset = ToyDataset(self.config, "val")
        items = shard.items(len(dataset))
        result = EvalResult()
        if not items:
            return result
        data = self.collate([dataset[i] for i, _ in items])
        with torch.no_grad():
            geometry, logits = model(data["x"].to(device), data["token"].to(device))
        mse = (geometry.float().cpu() - data["y"]).square().mean(dim=1)
        correct = (logits.argmax(-1).cpu() == data["label"]).float()
        for k, (_, weight) in enumerate(items):
            result.add({"mse": float(mse[k]), "accuracy": float(correct[k])}, weight)
        return result

    def export(self, model: nn.Module, path: Path) -> Path:
        """`path` (safetensors weights) and `path` with suffix .json (the task config)."""
        with atomic_path(path) as tmp:
            safetensors.torch.save_model(model, str(tmp))
        save_config(self.config, Path(path).with_suffix(".json"))
        return Path(path)
