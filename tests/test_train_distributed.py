"""`torchrun` with 2 CPU processes (gloo) trains the same weights as 1 process with the same global batch."""

import shutil
import subprocess
import sys

import pytest
import torch

from pano3d.train.checkpoint import checkpoint_dirs
from pano3d.train.distributed import ShardedBatchSampler
from pano3d.train.logging import read_log
from pano3d.train.trainer import Trainer, seed_everything
from support.train_support import REPO, load_weights, subprocess_env, toy_config, write_config


def test_shards_partition_the_global_batches():
    one = ShardedBatchSampler(22, batch_size=4, world_size=1, seed=5)
    ranks = [ShardedBatchSampler(22, batch_size=2, world_size=2, rank=r, seed=5) for r in range(2)]
    for epoch in (0, 3):
        one.set_position(epoch, 0)
        for sampler in ranks:
            sampler.set_position(epoch, 0)
        combined = [a + b for a, b in zip(*ranks)]
        assert combined == list(one)
    assert len(one) == 5  # 22 // 4, the incomplete last batch is dropped
    one.set_position(3, 2)
    assert list(one) == combined[2:]
    one.set_position(0, 0)
    assert list(one) != combined  # epochs are shuffled differently


def test_unshuffled_order_is_identity():
    sampler = ShardedBatchSampler(6, batch_size=2, world_size=1, shuffle=False)
    assert list(sampler) == [[0, 1], [2, 3], [4, 5]]


def torchrun(config_path, *extra):
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "pano3d", "train", str(config_path), *extra]
    return subprocess.run(command, env=subprocess_env(), cwd=REPO, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_two_process_run_matches_one_process_with_the_same_global_batch(tmp_path):
    # dropout 0: each rank has its own RNG stream, so dropout masks could not match one process
    options = {"num_samples": 48, "hidden": 16, "dropout": 0.0}
    common = {"steps": 24, "task": {"name": "toy", "options": options}, "eval_every": 10,
              "checkpoint": {"every": 10, "keep_last": 3},
              "log": {"every": 4, "grad_norms_every": 8, "grad_norms_group": "geometry_decoder"}}
    two = toy_config(tmp_path / "two", data={"batch_size": 4}, **common)
    result = torchrun(write_config(two, tmp_path / "two.yaml"))
    assert result.returncode == 0, result.stderr[-3000:]

    Trainer(toy_config(tmp_path / "one", data={"batch_size": 8}, **common)).fit()
    expected = load_weights(tmp_path / "one" / "model.safetensors")
    got = load_weights(tmp_path / "two" / "model.safetensors")
    seed_everything(two.seed)
    initial = Trainer(two).task.build_model().state_dict()
    # DDP averages per-rank mean gradients ((g0 + g1) / 2) where one process averages all 8
    # samples at once: equal in exact arithmetic, different float summation order. Over 24 AdamW
    # steps these ~1e-7 relative differences stay far below 1e-4.
    for name in expected:
        torch.testing.assert_close(got[name], expected[name], rtol=1e-4, atol=1e-5, msg=name)
    # training moved the weights far more than the tolerance, so the comparison means something
    assert float((expected["trunk.0.weight"] - initial["trunk.0.weight"]).abs().max()) > 1e-2
    # only rank 0 logged: one start record, metrics averaged over ranks, checkpoints present
    records = read_log(tmp_path / "two" / "log.jsonl")
    starts = [r for r in records if r["kind"] == "info"]
    assert len(starts) == 1 and starts[0]["world_size"] == 2
    assert [r["step"] for r in records if r["kind"] == "train"] == [4, 8, 12, 16, 20, 24]
    assert [r["step"] for r in records if r["kind"] == "grad_norms"] == [0, 8, 16]
    assert [p.name for p in checkpoint_dirs(tmp_path / "two")][-1] == "step-00000024"

    one_losses = [r["loss"] for r in read_log(tmp_path / "one" / "log.jsonl") if r["kind"] == "train"]
    two_losses = [r["loss"] for r in records if r["kind"] == "train"]
    assert two_losses == pytest.approx(one_losses, rel=1e-4)

    # resuming the 2-process run from its step-10 checkpoint reproduces it bit for bit
    resumed_dir = tmp_path / "two_resumed"
    (resumed_dir / "checkpoints").mkdir(parents=True)
    shutil.copytree(tmp_path / "two" / "checkpoints" / "step-00000010",
                    resumed_dir / "checkpoints" / "step-00000010")
    result = torchrun(tmp_path / "two.yaml", "--resume", f"run_dir={resumed_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    resumed = load_weights(resumed_dir / "model.safetensors")
    for name in got:
        assert torch.equal(resumed[name], got[name]), name


def test_device_resolution(monkeypatch):
    from pano3d.errors import UserError
    from pano3d.train.distributed import init_distributed, resolve_device

    assert resolve_device("cpu", 3) == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto", 1) == torch.device("cuda:1")
    assert resolve_device("cuda", 2) == torch.device("cuda:2")
    assert resolve_device("cuda:0", 2) == torch.device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto", 1) == torch.device("cpu")
    with pytest.raises(UserError, match="CUDA is not available"):
        resolve_device("cuda", 0)
    for key in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        monkeypatch.delenv(key, raising=False)
    ctx = init_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.is_main, ctx.enabled, ctx.owns_group) == (0, 1, True, False, False)
    assert ctx.mean_scalars({"a": 1.5}) == {"a": 1.5}
