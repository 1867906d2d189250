"""The probe workload of a model: its transformer blocks and other linears at the run's real shapes.

A `Workload` lists each distinct block shape once (with how many blocks of that shape the model
has) and each distinct leftover linear shape once (linears outside the blocks' attention and MLP:
cross-attention projections, heads). Timing runs the real modules (the model's own weights) on
seeded random tokens (batch, tokens, dim); the estimated cost of a forward pass is the sum of
count x time over the items. A block item runs the pre-norm attention + MLP residual steps
(`x + attn(norm1(x), pos)`, then `+ mlp(norm2(.))`) with a token grid for RoPE.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import nn

from pano3d.layers.attention import SelfAttention
from pano3d.runtime.streams import run_streams, split_evenly


def is_block(module: nn.Module) -> bool:
    """A pre-norm transformer block: `norm1`, a `SelfAttention` `attn` and an `mlp`."""
    return isinstance(getattr(module, "attn", None), SelfAttention) and all(
        hasattr(module, name) for name in ("norm1", "norm2", "mlp")
    )


@dataclass
class WorkItem:
    """One distinct shape: `path` names a representative module inside the model."""

    kind: str  # "block" | "linear"
    path: str
    count: int
    signature: tuple


@dataclass
class Workload:
    """What the precision probe runs: items at (batch, grid) tokens; `grid` = (rows, cols)."""

    items: list[WorkItem] = field(default_factory=list)
    batch: int = 1
    grid: tuple[int, int] = (14, 14)

    @property
    def tokens(self) -> int:
        return self.grid[0] * self.grid[1]

    def signature(self) -> dict:
        """What identifies this workload in the probe cache (shapes, not weights)."""
        return {
            "batch": self.batch,
            "grid": list(self.grid),
            "items": [[i.kind, i.count, list(i.signature)] for i in self.items],
        }


def _block_signature(block: nn.Module) -> tuple:
    attn = block.attn
    return (
        attn.num_heads * attn.head_dim,
        attn.num_heads,
        type(attn.q_norm).__name__,
        attn.rope is not None,
        block.mlp.fc1.out_features if hasattr(block.mlp, "fc1") else 0,
    )


def model_workload(model: nn.Module, grid: tuple[int, int], batch: int) -> Workload:
    """The workload of `model` for frames of `grid` patches, `batch` frames per call."""
    by_signature: dict[tuple, WorkItem] = {}
    inside: set[int] = set()
    for path, module in model.named_modules():
        if is_block(module):
            signature = ("block", *_block_signature(module))
            inside.update(id(m) for part in (module.attn, module.mlp) for m in part.modules())
            item = by_signature.setdefault(signature, WorkItem("block", path, 0, signature[1:]))
            item.count += 1
    for path, module in model.named_modules():
        if isinstance(module, nn.Linear) and id(module) not in inside:
            signature = ("linear", module.in_features, module.out_features, module.bias is not None)
            item = by_signature.setdefault(signature, WorkItem("linear", path, 0, signature[1:]))
            item.count += 1
    items = list(by_signature.values())
    total = sum(_weight_elements(model, i) for i in items)
    # linears that hold < MIN_SHARE of the weights cost little and are left out of the probe
    items = [i for i in items if i.kind == "block" or _weight_elements(model, i) >= MIN_SHARE * total]
    return Workload(items, max(1, int(batch)), (int(grid[0]), int(grid[1])))


MIN_SHARE = 0.02


def _weight_elements(model: nn.Module, item: WorkItem) -> int:
    """Weight elements the item stands for (a proxy of its FLOPs per token), all copies counted."""
    module = model.get_submodule(item.path)
    return item.count * sum(p.numel() for p in module.parameters() if p.dim() >= 2)


def grid_positions(grid: tuple[int, int], batch: int) -> torch.Tensor:
    """(batch, rows*cols, 2) int64 (y, x) patch positions."""
    rows, cols = grid
    y, x = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
    return torch.stack((y.flatten(), x.flatten()), dim=-1)[None].expand(batch, -1, -1)


def item_runner(
    model: nn.Module, item: WorkItem, workload: Workload, streams: int = 1
) -> Callable[[], torch.Tensor]:
    """A call running `item` (looked up in `model` now, so after any module swap) on fixed inputs;
    it returns the item's contribution (the residual delta of a block, the output of a linear).
    With `streams` > 1 the call's frames are split over that many frame streams."""
    run = _item_call(model, item, workload)
    if streams < 2 or workload.batch < 2:
        return run
    parts = split_evenly(workload.batch, streams)
    return lambda: torch.cat(run_streams(run, parts))


def _item_call(model: nn.Module, item: WorkItem, workload: Workload) -> Callable[..., torch.Tensor]:
    """run(frames=slice(None)) -> the item's contribution for those frames of the workload."""
    module = model.get_submodule(item.path)
    generator = torch.Generator().manual_seed(0)
    param = next(module.parameters(), None)
    device = param.device if param is not None else torch.device("cpu")
    if item.kind == "linear":
        in_features = item.signature[0]
        x = torch.randn(workload.batch, workload.tokens, in_features, generator=generator).to(device)
        return lambda frames=slice(None): module(x[frames]).flatten(0, 1)
    dim = item.signature[0]
    x = torch.randn(workload.batch, workload.tokens, dim, generator=generator).to(device)
    pos = grid_positions(workload.grid, workload.batch).to(device)

    def run(frames: slice = slice(None)) -> torch.Tensor:
        xs = x[frames]
        y = xs + module.attn(module.norm1(xs), pos[frames])
        return (y + module.mlp(module.norm2(y))) - xs

    return run


def default_grid(image_side: int, patch_size: int) -> tuple[int, int]:
    """Square patch grid of an image side (at least 1x1)."""
    side = max(1, math.ceil(image_side / max(1, patch_size)))
    return side, side


def bucket_side(grid: tuple[int, int]) -> int:
    """The side of the square patch grid standing for `grid` in the probe: sqrt(rows * cols)
    rounded to the nearest half octave (..., 8, 11, 16, 23, 32, 45, ...), so runs of one model at
    nearby resolutions and aspect ratios share one probe."""
    side = math.sqrt(max(1, grid[0] * grid[1]))
    return max(1, round(2 ** (round(2 * math.log2(side)) / 2)))


def bucketed(workload: Workload, batch: int) -> Workload:
    """`workload` at `batch` frames per call and its resolution bucket's square grid: what the
    inference probe times, the same for every frame count (shapes only; the items are kept)."""
    side = bucket_side(workload.grid)
    return Workload(list(workload.items), max(1, int(batch)), (side, side))
