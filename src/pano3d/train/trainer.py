"""The generic training loop: one process or `torchrun` + DistributedDataParallel.

    result = Trainer(cfg).fit()                   # fresh run in cfg.run_dir
    result = Trainer(cfg, resume=True).fit()      # continue from the newest checkpoint, exactly

Per step: forward under autocast (bf16 where supported), backward, total-norm clipping, AdamW,
LR schedule. Every rank evaluates its shard of the validation set; rank 0 logs and writes
checkpoints; all ranks meet at barriers around checkpoints. Resume restores weights, optimiser,
scheduler, each rank's RNG states and the data position, so the resumed run computes the same
updates as an uninterrupted one (bit for bit on CPU with `deterministic: true`).
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from pano3d.config import save_config, to_dict
from pano3d.errors import NonFiniteError, UserError
from pano3d.runtime.precision import resolve_precision
from pano3d.train.checkpoint import (
    TrainState,
    capture_rng_state,
    latest_checkpoint,
    load_checkpoint,
    load_weights,
    restore_rng_state,
    save_checkpoint,
)
from pano3d.train.config import TrainConfig
from pano3d.train.distributed import DistContext, ShardedBatchSampler, init_distributed, shutdown_distributed
from pano3d.train.grad_norms import per_loss_grad_norms
from pano3d.train.logging import RunLogger, console
from pano3d.train.optim import build_optimizer, parameters_of_group
from pano3d.train.schedule import build_scheduler
from pano3d.train.stop import StopRequest, TrainingStopped
from pano3d.train.task import EvalShard, StepOutput, TrainingTask, combine_eval_results
from pano3d.train.tasks import build_task


@dataclass
class TrainResult:
    state: TrainState
    run_dir: Path
    export_path: Path | None
    eval_metrics: dict[str, float] = field(default_factory=dict)
    precision: str = "fp32"


def move_to_device(value: Any, device: torch.device) -> Any:
    """Tensors anywhere inside dicts / lists / tuples go to `device`; other values are kept."""
    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, dict):
        return {k: move_to_device(v, device) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(move_to_device(v, device) for v in value)
    return value


def clip_gradients(optimizer, trainable: list, max_norm: float, per_group: bool) -> float:
    """Clip to `max_norm` (0 = no clipping), over all parameters or per named group (a group and its
    `.no_decay` twin count as one). Returns the total norm before clipping."""
    limit = max_norm if max_norm > 0 else float("inf")
    if not per_group:
        return float(torch.nn.utils.clip_grad_norm_(trainable, limit))
    named: dict[str, list] = {}
    for group in optimizer.param_groups:
        named.setdefault(group["name"].removesuffix(".no_decay"), []).extend(group["params"])
    norms = [torch.nn.utils.clip_grad_norm_(params, limit) for params in named.values()]
    return float(torch.stack(norms).norm()) if norms else 0.0


def ignore_stop_signals(worker_id: int) -> None:
    """DataLoader workers leave SIGTERM / SIGINT to the main process, which stops gracefully."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


class Trainer:
    def __init__(self, cfg: TrainConfig, task: TrainingTask | None = None, resume: bool = False) -> None:
        self.cfg = cfg
        self.task = task if task is not None else build_task(cfg.task)
        self.resume = resume
        self.run_dir = Path(cfg.run_dir)

    def fit(self) -> TrainResult:
        """Train to `cfg.steps`, evaluate and export; restores global torch settings on exit."""
        saved_threads = torch.get_num_threads()
        saved_deterministic = torch.are_deterministic_algorithms_enabled()
        ctx = init_distributed(self.cfg.device)
        try:
            if self.cfg.threads:
                torch.set_num_threads(self.cfg.threads)
            if self.cfg.deterministic:
                os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
                torch.use_deterministic_algorithms(True)
            return self._fit(ctx)
        finally:
            torch.set_num_threads(saved_threads)
            torch.use_deterministic_algorithms(saved_deterministic)
            shutdown_distributed(ctx)

    def _check_output_paths(self) -> None:
        """Fail before training, not after it, when run_dir or export_path cannot be created."""
        targets = [("run_dir", self.run_dir)]
        if self.cfg.export_path:
            targets.append(("export_path", Path(self.cfg.export_path).parent))
        for key, folder in targets:
            existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
            if existing is not None and not existing.is_dir():
                where = f"{folder} is a file" if existing == folder else f"{existing} is a file"
                raise UserError(
                    f"config key '{key}': {where}, so the folder {folder} cannot be created; "
                    "choose another path"
                )

    def _check_run_dir(self) -> Path | None:
        self._check_output_paths()
        checkpoint = latest_checkpoint(self.run_dir)
        if self.resume and checkpoint is None:
            folder = self.run_dir / "checkpoints"
            raise UserError(f"--resume: no checkpoint in {folder}; run without --resume")
        if not self.resume and checkpoint is not None:
            raise UserError(
                f"run folder {self.run_dir} already has checkpoints; pass --resume to continue it "
                "or choose another run_dir=..."
            )
        return checkpoint

    def _fit(self, ctx: DistContext) -> TrainResult:
        cfg, task = self.cfg, self.task
        checkpoint = self._check_run_dir()
        seed_everything(cfg.seed)  # identical model init on every rank
        model = task.build_model()
        if cfg.init_weights is not None and checkpoint is None:
            load_weights(cfg.init_weights, model)
        model.to(ctx.device)
        precision = resolve_precision(cfg.precision, ctx.device, model=model, train=True)
        if ctx.enabled:  # every rank runs rank 0's choice (each measured on its own)
            shared = [precision]
            dist.broadcast_object_list(shared, src=0)
            precision = shared[0]
        specs = task.parameter_groups(model)
        optimizer = build_optimizer(model, specs, cfg.optim)
        scheduler = build_scheduler(optimizer, cfg.schedule, cfg.steps)
        grad_norm_params = parameters_of_group(model, specs, cfg.log.grad_norms_group)
        trainable = [p for p in model.parameters() if p.requires_grad]
        seed_everything(cfg.seed + ctx.rank)  # per-rank streams (dropout, augmentation)

        state = TrainState()
        if checkpoint is not None:
            state = self._restore(checkpoint, model, optimizer, scheduler, ctx)
            console(
                f"resuming {self.run_dir} at step {state.step} of {cfg.steps} from {checkpoint} "
                f"(epoch {state.epoch}, batch {state.batch_in_epoch})"
            )
        elif ctx.is_main:
            save_config(cfg, self.run_dir / "config.yaml")

        train_model = model
        if ctx.enabled:
            device_ids = [ctx.device] if ctx.device.type == "cuda" else None
            train_model = DistributedDataParallel(
                model, device_ids=device_ids, find_unused_parameters=cfg.find_unused_parameters
            )

        dataset = task.build_dataset("train")
        sampler = ShardedBatchSampler(
            len(dataset), cfg.data.batch_size, ctx.world_size, ctx.rank, cfg.seed, cfg.data.shuffle
        )
        if len(sampler) == 0:
            raise UserError(
                f"the training set has {len(dataset)} samples, fewer than one global batch "
                f"(data.batch_size {cfg.data.batch_size} × {ctx.world_size} processes); lower data.batch_size"
            )
        logger = RunLogger(
            self.run_dir, ctx.is_main, cfg.steps, state.step, cfg.log.tensorboard, cfg.log.progress
        )
        logger.log("info", state.step, {
            "event": "resume" if checkpoint else "start", "world_size": ctx.world_size, "ddp": ctx.enabled,
            "device": str(ctx.device), "precision": precision.name, "tensorboard": logger.has_tensorboard,
            "precision_notes": precision.notes,
        })
        last_eval: dict[str, float] = {}
        skipped_in_a_row = 0
        with StopRequest() as stop, contextlib.closing(logger):
            for batch in self._batches(dataset, sampler, state):
                lrs = {f"lr/{g['name']}": g["lr"] for g in optimizer.param_groups}  # used by this update
                log_norms = bool(cfg.log.grad_norms_every) and state.step % cfg.log.grad_norms_every == 0
                out, grad_norm, norms = self._step(
                    train_model, batch, state.step, precision, optimizer, trainable,
                    grad_norm_params if log_norms else None, ctx.device,
                )
                if norms:
                    logger.log("grad_norms", state.step, {f"grad_norm/{k}": v for k, v in norms.items()})
                if out is None:  # non-finite step skipped (cfg.nonfinite == "skip")
                    skipped_in_a_row += 1
                    logger.log(
                        "info", state.step, {"event": "nonfinite_skipped", "in_a_row": skipped_in_a_row}
                    )
                    if skipped_in_a_row >= cfg.nonfinite_max_skips:
                        raise NonFiniteError(
                            f"{skipped_in_a_row} steps in a row had a non-finite loss or gradient (last at "
                            f"step {state.step}); training diverged: lower optim.lr or check the data"
                        )
                    scheduler.step()
                    state.step += 1
                    self._advance_position(state, len(sampler))
                    due = cfg.checkpoint.every and state.step % cfg.checkpoint.every == 0
                    if due or state.step == cfg.steps:
                        self._save(model, optimizer, scheduler, state, ctx)
                    continue
                skipped_in_a_row = 0
                scheduler.step()
                state.step += 1
                self._advance_position(state, len(sampler))

                loss_value = float(out.loss.detach())
                logger.progress(state.step, loss_value)
                if state.step % cfg.log.every == 0 or state.step == cfg.steps:
                    terms = {f"loss/{k}": float(v.detach()) for k, v in out.losses.items()}
                    record = {"loss": loss_value, **terms, **out.metrics}
                    record = ctx.mean_scalars(record)
                    rate = logger.steps_per_second(state.step)
                    logger.log("train", state.step, {**record, **lrs, "grad_norm": grad_norm,
                                                     "steps_per_s": rate, "epoch": state.epoch})
                if cfg.eval_every and state.step % cfg.eval_every == 0 and state.step < cfg.steps:
                    last_eval = self._evaluate(model, ctx, precision, logger, state.step)
                due = cfg.checkpoint.every and state.step % cfg.checkpoint.every == 0
                stopping = ctx.any_flag(stop.requested) and state.step < cfg.steps
                if due or stopping or state.step == cfg.steps:
                    self._save(model, optimizer, scheduler, state, ctx)
                if stopping:
                    name = stop.signal_name or "a signal on another rank"
                    logger.log("info", state.step, {"event": "stopped", "signal": name})
                    raise TrainingStopped(state.step, name)
            last_eval = self._evaluate(model, ctx, precision, logger, state.step)
            export_path = self._export(model, ctx)
        return TrainResult(state, self.run_dir, export_path, last_eval, precision.name)

    def _step(
        self, model, batch, step: int, precision, optimizer, trainable: list, norm_params: list | None,
        device: torch.device,
    ) -> tuple[StepOutput | None, float, dict[str, float]]:
        """One update: forward (autocast), optional per-loss grad norms, backward, clip, AdamW.

        A non-finite loss or gradient raises NonFiniteError (cfg.nonfinite "stop") or drops the update
        and returns None as the step output ("skip"); the weights are never touched by it.
        """
        model.train()
        batch = move_to_device(batch, device)
        with precision.autocast():
            out = self.task.training_step(model, batch, step)
        norms = per_loss_grad_norms(out.losses, norm_params) if norm_params is not None and out.losses else {}
        out.loss.backward()
        optim_cfg = self.cfg.optim
        grad_norm = clip_gradients(optimizer, trainable, optim_cfg.grad_clip, optim_cfg.clip_per_group)
        loss_value = float(out.loss.detach())
        # grads are all-reduced, so every rank agrees on the norm; the loss is checked alone only
        # in a single process (ranks could disagree on it)
        single = not (dist.is_available() and dist.is_initialized())
        if not np.isfinite(grad_norm) or (single and not np.isfinite(loss_value)):
            if self.cfg.nonfinite == "skip":
                optimizer.zero_grad(set_to_none=True)
                return None, grad_norm, norms
            bad_terms = [k for k, v in out.losses.items() if not bool(torch.isfinite(v.detach()).all())]
            raise NonFiniteError(
                f"non-finite gradient at step {step} (loss {loss_value:.4g}"
                + (f"; non-finite terms: {', '.join(bad_terms)}" if bad_terms else "")
                + "); lower optim.lr, check the data, use precision=fp32, or set nonfinite=skip"
            )
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return out, grad_norm, norms

    def _batches(self, dataset: Any, sampler: ShardedBatchSampler, state: TrainState) -> Iterator[Any]:
        """Batches from the saved data position on, epoch after epoch, until `cfg.steps`."""
        cfg = self.cfg
        while state.step < cfg.steps:
            sampler.set_position(state.epoch, state.batch_in_epoch)
            if hasattr(dataset, "set_epoch"):  # datasets that draw sequences from (seed, epoch, index)
                dataset.set_epoch(state.epoch)
            loader = DataLoader(
                dataset, batch_sampler=sampler, collate_fn=self.task.collate,
                num_workers=cfg.data.num_workers,
                # worker seeds come from this generator, not from the global torch RNG
                generator=torch.Generator().manual_seed(cfg.seed * 100_003 + state.epoch),
                worker_init_fn=ignore_stop_signals if cfg.data.num_workers else None,
            )
            for batch in loader:
                yield batch
                if state.step >= cfg.steps:
                    return

    @staticmethod
    def _advance_position(state: TrainState, batches_per_epoch: int) -> None:
        state.batch_in_epoch += 1
        if state.batch_in_epoch == batches_per_epoch:
            state.epoch += 1
            state.batch_in_epoch = 0

    def _restore(self, path: Path, model, optimizer, scheduler, ctx: DistContext) -> TrainState:
        state, payload = load_checkpoint(path, model)
        if payload["world_size"] != ctx.world_size or payload["batch_size"] != self.cfg.data.batch_size:
            raise UserError(
                f"checkpoint {path} was written by {payload['world_size']} process(es) with data.batch_size "
                f"{payload['batch_size']}; resume with the same (now {ctx.world_size} and "
                f"{self.cfg.data.batch_size}) to continue exactly"
            )
        optimizer.load_state_dict(payload["optimizer"])
        scheduler.load_state_dict(payload["scheduler"])
        restore_rng_state(payload["rng"][ctx.rank])
        return state

    def _save(self, model, optimizer, scheduler, state: TrainState, ctx: DistContext) -> None:
        rng = [capture_rng_state()]
        if ctx.enabled:
            rng = [None] * ctx.world_size
            dist.all_gather_object(rng, capture_rng_state())
        if ctx.is_main:
            extra = {
                "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": rng,
                "world_size": ctx.world_size, "batch_size": self.cfg.data.batch_size,
                "config": to_dict(self.cfg),
            }
            save_checkpoint(self.run_dir, model, state, extra, self.cfg.checkpoint.keep_last)
        ctx.barrier()

    def _evaluate(self, model, ctx: DistContext, precision, logger: RunLogger, step: int) -> dict[str, float]:
        """Every rank evaluates its shard of the validation set (the same number of items on each,
        `EvalShard`), then one all-gather combines them: no rank waits in a collective that
        another never reaches. RNG states are put back so evaluation never changes training."""
        rng = capture_rng_state()
        model.eval()
        with torch.no_grad(), precision.autocast():
            result = self.task.evaluate(model, ctx.device, EvalShard(ctx.rank, ctx.world_size))
        model.train()
        restore_rng_state(rng)
        results = [result]
        if ctx.enabled:
            results = [None] * ctx.world_size
            dist.all_gather_object(results, result)
        metrics = combine_eval_results(results)
        logger.log("eval", step, metrics)
        return metrics

    def _export(self, model, ctx: DistContext) -> Path | None:
        path = Path(self.cfg.export_path) if self.cfg.export_path else self.run_dir / "model.safetensors"
        if ctx.is_main:
            written = self.task.export(model, path)
            path = Path(written) if written is not None else path  # e.g. a model folder instead
        ctx.barrier()
        return path
