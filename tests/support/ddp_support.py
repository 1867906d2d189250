"""Runs `Trainer` in K spawned gloo processes (as `torchrun` would), with a deadline: a hang fails."""

from __future__ import annotations

import multiprocessing
import os
import socket
import traceback


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _worker(rank: int, world_size: int, port: int, runs: list[tuple[dict, bool]], errors) -> None:
    os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(world_size), "LOCAL_RANK": str(rank),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1"})
    try:
        import torch.distributed as dist

        from pano3d.config import from_dict
        from pano3d.train.config import TrainConfig
        from pano3d.train.distributed import init_distributed
        from pano3d.train.trainer import Trainer

        ctx = init_distributed("cpu")  # one group for every run (each run's fit() then joins it)
        try:
            for data, resume in runs:
                Trainer(from_dict(TrainConfig, data), resume=resume).fit()
        finally:
            if ctx.owns_group and dist.is_initialized():
                dist.destroy_process_group()
    except BaseException:  # reported to the parent, which fails the test with it
        errors.put(f"rank {rank}: {traceback.format_exc()}")


def run_ranks(runs: list[tuple[dict, bool]], world_size: int = 2, timeout: float = 240) -> None:
    """Each (TrainConfig dict, resume) in order on `world_size` processes; AssertionError on an error
    in any rank or when they are not all done within `timeout` seconds (a deadlock)."""
    context = multiprocessing.get_context("spawn")
    errors = context.Queue()
    port = _free_port()
    processes = [context.Process(target=_worker, args=(r, world_size, port, runs, errors))
                 for r in range(world_size)]  # fmt: skip
    for process in processes:
        process.start()
    for process in processes:
        process.join(timeout)
    hung = [r for r, p in enumerate(processes) if p.is_alive()]
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join()
    messages = []
    while not errors.empty():
        messages.append(errors.get())
    assert not hung, f"ranks {hung} still running after {timeout} s (deadlock)\n" + "\n".join(messages)
    assert not messages, "\n".join(messages)
    assert all(p.exitcode == 0 for p in processes), [p.exitcode for p in processes]


__all__ = ["run_ranks"]
