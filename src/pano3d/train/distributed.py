"""Process-group set-up for `torchrun` and a deterministic, resumable sharded batch sampler.

Launch: `torchrun --nproc_per_node K [--nnodes ... --rdzv-endpoint ...] -m pano3d train cfg.yaml`.
torchrun sets RANK / WORLD_SIZE / LOCAL_RANK; without them the run is a single process. Under
torchrun the run joins a process group and trains through DistributedDataParallel even as one
process (`--nproc_per_node 1`), so a one-GPU run takes the code path of a multi-GPU one.
Backend: nccl on CUDA, gloo on CPU.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist

from pano3d.errors import UserError


@dataclass
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    owns_group: bool = False  # this context created the process group (and destroys it)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """A process group is in use: several processes, or one launched by torchrun."""
        return self.world_size > 1 or self.owns_group

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def any_flag(self, flag: bool) -> bool:
        """True on every rank if `flag` is True on any rank (one all-reduce per call)."""
        if not self.enabled:
            return flag
        device = self.device if dist.get_backend() == "nccl" else torch.device("cpu")
        tensor = torch.tensor([1.0 if flag else 0.0], device=device)
        dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
        return bool(tensor.item() > 0)

    def mean_scalars(self, values: dict[str, float]) -> dict[str, float]:
        """Average scalar metrics over ranks (keys must match on every rank)."""
        if not self.enabled or not values:
            return values
        keys = sorted(values)
        # gloo reduces CPU tensors, nccl CUDA tensors
        device = self.device if dist.get_backend() == "nccl" else torch.device("cpu")
        tensor = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=device)
        dist.all_reduce(tensor)
        return {k: float(v) / self.world_size for k, v in zip(keys, tensor.tolist())}


def resolve_device(requested: str, local_rank: int) -> torch.device:
    """`auto` picks cuda:<local_rank> when CUDA is available, else cpu."""
    if requested == "auto":
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    if requested.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UserError(f"device {requested!r} requested but CUDA is not available; use --device cpu")
        return torch.device(requested if ":" in requested else f"cuda:{local_rank}")
    return torch.device("cpu")


def init_distributed(requested_device: str) -> DistContext:
    """Join the process group if launched by torchrun; otherwise a single-process context."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(requested_device, local_rank)
    launched = "TORCHELASTIC_RUN_ID" in os.environ  # by torchrun, also with one process
    owns_group = (world_size > 1 or launched) and not dist.is_initialized()
    if owns_group:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        backend = "nccl" if device.type == "cuda" else "gloo"
        timeout = datetime.timedelta(minutes=30)
        dist.init_process_group(backend, rank=rank, world_size=world_size, timeout=timeout)
    return DistContext(rank, world_size, local_rank, device, owns_group)


def shutdown_distributed(ctx: DistContext) -> None:
    """Destroy the process group if `ctx` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


class ShardedBatchSampler:
    """Yields this rank's index batches; the data position is (epoch, batch index in the epoch).

    Each epoch draws one permutation of `range(num_samples)` from a generator seeded with
    `seed + epoch` (identity order when `shuffle=False`), cuts it into global batches of
    `batch_size * world_size` (an incomplete last one is dropped) and gives rank r the slice
    `[r * batch_size, (r + 1) * batch_size)` of each. So K processes with batch b see exactly
    the samples one process with batch K·b sees, and `start_batch` resumes mid-epoch without
    loading the skipped samples.
    """

    def __init__(
        self, num_samples: int, batch_size: int, world_size: int = 1, rank: int = 0,
        seed: int = 0, shuffle: bool = True,
    ) -> None:
        self.num_samples = num_samples
        self.batch_size = batch_size
        self.world_size = world_size
        self.rank = rank
        self.seed = seed
        self.shuffle = shuffle
        self.epoch = 0
        self.start_batch = 0

    def set_position(self, epoch: int, start_batch: int) -> None:
        self.epoch = epoch
        self.start_batch = start_batch

    def __len__(self) -> int:
        """Batches per epoch (the same on every rank)."""
        return self.num_samples // (self.batch_size * self.world_size)

    def epoch_order(self, epoch: int) -> list[int]:
        if not self.shuffle:
            return list(range(self.num_samples))
        generator = torch.Generator().manual_seed(self.seed + epoch)
        return torch.randperm(self.num_samples, generator=generator).tolist()

    def __iter__(self) -> Iterator[list[int]]:
        # unshuffled: a lazy range, so virtual datasets with billions of items cost no memory
        order = self.epoch_order(self.epoch) if self.shuffle else range(self.num_samples)
        global_batch = self.batch_size * self.world_size
        for batch_index in range(self.start_batch, len(self)):
            start = batch_index * global_batch + self.rank * self.batch_size
            yield list(order[start : start + self.batch_size])
