"""In-process trainer runs on the toy task: learning, exact resume, logs, errors."""

import shutil

import pytest
import torch

from pano3d.errors import UserError
from pano3d.train.checkpoint import checkpoint_dirs, latest_checkpoint
from pano3d.train.logging import read_log
from pano3d.train.trainer import Trainer
from support.train_support import load_weights, toy_config


def test_run_learns_logs_checkpoints_and_exports(tmp_path):
    cfg = toy_config(tmp_path / "run", steps=60, eval_every=20,
                     log={"grad_norms_every": 10, "grad_norms_group": "geometry_decoder"})
    result = Trainer(cfg).fit()
    assert result.state.step == 60 and result.export_path.is_file()
    records = read_log(tmp_path / "run" / "log.jsonl")
    train = [r for r in records if r["kind"] == "train"]
    assert [r["step"] for r in train] == list(range(5, 61, 5))
    assert train[-1]["loss"] < train[0]["loss"]
    assert [r["step"] for r in records if r["kind"] == "eval"] == [20, 40, 60]
    norms = [r for r in records if r["kind"] == "grad_norms"]
    assert [r["step"] for r in norms] == list(range(0, 60, 10))
    assert norms[0]["grad_norm/geometry"] > 0 and norms[0]["grad_norm/semantic"] > 0
    # 40 samples / batch 8 = 5 batches per epoch
    assert train[-1]["epoch"] == 12
    assert [p.name for p in checkpoint_dirs(tmp_path / "run")] == ["step-00000050", "step-00000060"]
    assert (tmp_path / "run" / "config.yaml").is_file()


def test_lr_follows_schedule_in_log(tmp_path):
    cfg = toy_config(tmp_path / "run", steps=20, log={"every": 1})
    Trainer(cfg).fit()
    lrs = [r["lr/segmentation"] for r in read_log(tmp_path / "run" / "log.jsonl") if r["kind"] == "train"]
    base = 5e-3
    assert lrs[:5] == pytest.approx([base / 4, base / 2, 3 * base / 4, base, base])
    assert lrs[9] == pytest.approx(base) and lrs[10] == pytest.approx(base / 2)  # decay at 0.5 × 20
    assert lrs[16] == pytest.approx(base / 4)  # and at 0.8 × 20


def test_resume_from_a_middle_checkpoint_is_bit_exact(tmp_path, capsys):
    full = toy_config(tmp_path / "full", steps=30, eval_every=7)
    Trainer(full).fit()
    # a second run folder holding only the step-20 checkpoint of the first, as if killed after it
    partial = tmp_path / "partial" / "checkpoints"
    partial.mkdir(parents=True)
    shutil.copytree(tmp_path / "full" / "checkpoints" / "step-00000020", partial / "step-00000020")
    with pytest.raises(UserError, match="already has checkpoints; pass --resume"):
        Trainer(toy_config(tmp_path / "partial", steps=30, eval_every=7)).fit()
    capsys.readouterr()
    result = Trainer(toy_config(tmp_path / "partial", steps=30, eval_every=7), resume=True).fit()
    assert result.state.step == 30
    console = capsys.readouterr().err  # the console says where the run continues from
    assert f"resuming {tmp_path / 'partial'} at step 20 of 30 from " in console and "step-00000020" in console
    expected = load_weights(tmp_path / "full" / "model.safetensors")
    got = load_weights(tmp_path / "partial" / "model.safetensors")
    assert expected.keys() == got.keys()
    for name in expected:
        assert torch.equal(expected[name], got[name]), name
    # the log of the resumed run continues from the checkpoint step
    steps = [r["step"] for r in read_log(tmp_path / "partial" / "log.jsonl") if r["kind"] == "train"]
    assert steps == [25, 30]


def test_dropout_and_order_matter_so_the_resume_test_can_fail(tmp_path):
    a = Trainer(toy_config(tmp_path / "a", steps=10)).fit()
    b = Trainer(toy_config(tmp_path / "b", steps=10, seed=4)).fit()
    wa, wb = load_weights(a.export_path), load_weights(b.export_path)
    assert not torch.equal(wa["trunk.0.weight"], wb["trunk.0.weight"])


def test_resume_errors(tmp_path):
    with pytest.raises(UserError, match="--resume: no checkpoint"):
        Trainer(toy_config(tmp_path / "none"), resume=True).fit()
    Trainer(toy_config(tmp_path / "r", steps=10)).fit()
    with pytest.raises(UserError, match="data.batch_size 8; resume with the same"):
        Trainer(toy_config(tmp_path / "r", steps=20, data={"batch_size": 4}), resume=True).fit()
    assert latest_checkpoint(tmp_path / "r").name == "step-00000010"


def test_batch_larger_than_dataset_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="fewer than one global batch"):
        Trainer(toy_config(tmp_path / "r", data={"batch_size": 64})).fit()


def test_non_finite_loss_stops_with_a_clear_error(tmp_path):
    cfg = toy_config(tmp_path / "r", task={"name": "toy", "options": {"semantic_weight": float("nan")}})
    with pytest.raises(UserError, match="non-finite gradient at step 0"):
        Trainer(cfg).fit()


def test_restores_global_torch_settings(tmp_path):
    threads = torch.get_num_threads()
    Trainer(toy_config(tmp_path / "r", steps=5, threads=1)).fit()
    assert torch.get_num_threads() == threads
    assert not torch.are_deterministic_algorithms_enabled()


def test_auto_precision_is_measured_and_logged(tmp_path):
    from pano3d.runtime.precision import probe_bf16

    result = Trainer(toy_config(tmp_path / "r", steps=6, precision="auto")).fit()
    assert result.precision in (("fp32", "bf16") if probe_bf16(torch.device("cpu")) else ("fp32",))
    start = next(r for r in read_log(tmp_path / "r" / "log.jsonl") if r["kind"] == "info")
    assert start["precision"] == result.precision
    assert start["precision_notes"] and start["precision_notes"][0].startswith("precision auto -> ")
    weights = load_weights(result.export_path)
    assert all(t.dtype == torch.float32 and torch.isfinite(t).all() for t in weights.values())  # fp32 master


def _two_group_optimizer():
    big, small = torch.nn.Parameter(torch.zeros(3)), torch.nn.Parameter(torch.zeros(4))
    big_nd = torch.nn.Parameter(torch.zeros(2))
    opt = torch.optim.AdamW([
        {"name": "decoder", "params": [big]}, {"name": "decoder.no_decay", "params": [big_nd]},
        {"name": "head", "params": [small]},
    ])  # fmt: skip
    big.grad = torch.tensor([30.0, 40.0, 0.0])
    big_nd.grad = torch.zeros(2)
    small.grad = torch.tensor([0.3, 0.4, 0.0, 0.0])
    return opt, [big, big_nd, small]


def test_per_group_clipping_keeps_small_groups_untouched():
    from pano3d.train.trainer import clip_gradients

    opt, params = _two_group_optimizer()
    total = clip_gradients(opt, params, 1.0, per_group=True)
    assert total == pytest.approx((50.0**2 + 0.5**2) ** 0.5, rel=1e-5)
    assert float(params[0].grad.norm()) == pytest.approx(1.0, rel=1e-4)
    assert torch.allclose(params[2].grad, torch.tensor([0.3, 0.4, 0.0, 0.0]))  # below the limit

    opt, params = _two_group_optimizer()
    clip_gradients(opt, params, 1.0, per_group=False)  # one global norm shrinks the small group too
    assert float(params[2].grad.norm()) < 0.02
