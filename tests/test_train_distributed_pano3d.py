"""The Pano3D task under DDP (2 gloo processes), both backbones: training, evaluation on every rank (no
deadlock), checkpoints, an exact resume and the export; sharded evaluation equals the single-process one."""

from __future__ import annotations

import math

import pytest
import torch

from pano3d.data.synth.writer import generate_dataset
from pano3d.train.checkpoint import checkpoint_dirs
from pano3d.train.logging import read_log
from pano3d.train.task import EvalShard, combine_eval_results
from pano3d.train.toy_task import ToyConfig, ToyModel, ToyTask
from support.ddp_support import run_ranks
from support.train_support import load_weights


def test_shards_cover_every_item_once_with_equal_lengths():
    for n in (0, 1, 2, 5):
        shards = [EvalShard(r, 2).items(n) for r in range(2)]
        assert len(shards[0]) == len(shards[1]) == -(-n // 2)
        weighted = sorted(i for shard in shards for i, w in shard if w == 1.0)
        assert weighted == list(range(n))


def test_sharded_evaluation_equals_the_whole_one():
    task = ToyTask(ToyConfig(val_samples=7, dropout=0.0))
    torch.manual_seed(0)
    model = ToyModel(task.config).eval()
    whole = combine_eval_results([task.evaluate(model, torch.device("cpu"), EvalShard())])
    parts = [task.evaluate(model, torch.device("cpu"), EvalShard(r, 3)) for r in range(3)]
    assert sum(p.count for p in parts) == 7
    assert combine_eval_results(parts) == pytest.approx(whole, rel=1e-6)


def _config(tmp_path, run: str, model: str, steps: int) -> dict:
    data = {"scenes": 1, "frames": 6, "size": [32, 32], "workers": 1}
    options = {
        "stage": "joint", "model": model, "text_encoder": "hash:32",
        "train_data": {"root": str(tmp_path / "train"), "seed": 5, **data},
        "val_data": {"root": str(tmp_path / "val"), "seed": 6, **data},
        "sampler": {"num_frames": 3, "min_stride": 1, "max_stride": 1},
        "sequences_per_scene": 2,
        "transform": {"size": [28, 28] if model == "tiny_all_to_all" else [32, 32], "jitter": None},
        "losses": {"set_criterion": {"num_points": 64, "match_num_points": 64},
                   "two_phase": {"num_update_views": 2}},
    }  # fmt: skip
    return {
        "run_dir": str(tmp_path / run), "steps": steps, "seed": 0, "device": "cpu", "precision": "fp32",
        "deterministic": True, "threads": 1, "eval_every": 1,
        "task": {"name": "pano3d", "options": options}, "optim": {"lr": 1e-3},
        "schedule": {"warmup_steps": 0, "decay_factor": 1.0},  # constant LR: runs of 2 and 3 steps agree
        "checkpoint": {"every": 1, "keep_last": 5},
        "log": {"every": 1, "progress": False, "tensorboard": False},
    }  # fmt: skip


@pytest.mark.slow
def test_two_processes_train_evaluate_resume_and_export_both_backbones(tmp_path):
    for split, seed in (("train", 5), ("val", 6)):  # generated once, before the ranks start
        generate_dataset(tmp_path / split, scenes=1, frames=6, size=(32, 32), seed=seed, progress=False)
    runs = []
    for model in ("tiny", "tiny_all_to_all"):
        runs += [
            (_config(tmp_path, f"{model}_whole", model, 3), False),
            (_config(tmp_path, f"{model}_cut", model, 2), False),
            (_config(tmp_path, f"{model}_cut", model, 3), True),  # resumed from its step-2 checkpoint
        ]
    run_ranks(runs, world_size=2, timeout=300)
    for model in ("tiny", "tiny_all_to_all"):
        whole, cut = tmp_path / f"{model}_whole", tmp_path / f"{model}_cut"
        records = read_log(whole / "log.jsonl")
        evals = [r for r in records if r["kind"] == "eval"]
        assert [r["step"] for r in evals] == [1, 2, 3]
        for key in ("val_loss_geometry", "val_loss_semantic"):
            assert all(math.isfinite(r[key]) for r in evals), key
        assert [r["world_size"] for r in records if r["kind"] == "info"] == [2]
        assert [p.name for p in checkpoint_dirs(whole)][-1] == "step-00000003"
        resumed = [r for r in read_log(cut / "log.jsonl") if r["kind"] == "info"]
        assert [r["event"] for r in resumed] == ["start", "resume"]
        expected = load_weights(whole / "model" / "model.safetensors")
        got = load_weights(cut / "model" / "model.safetensors")
        assert expected.keys() == got.keys()
        for name in expected:  # the resumed 2-process run is the uninterrupted one, bit for bit
            assert torch.equal(got[name], expected[name]), (model, name)


@pytest.mark.slow
def test_two_processes_train_a_head_whose_depth_read_out_has_no_loss(tmp_path):
    # recipe v2 phase C: dense read-outs on, depth weight 0; DDP stopped at the first step
    # ("parameters that were not used in producing loss") before those read-outs were frozen
    generate_dataset(tmp_path / "train", scenes=1, frames=6, size=(32, 32), seed=5, progress=False)
    generate_dataset(tmp_path / "val", scenes=1, frames=6, size=(32, 32), seed=6, progress=False)
    config = _config(tmp_path, "dense_aux", "tiny", 2)
    options = config["task"]["options"]
    options["model_overrides"] = {"head": {"dense_aux": True}}
    options["losses"]["dense_aux"] = {"class_weight": 0.5, "embed_weight": 0.5, "depth_weight": 0.0}
    run_ranks([(config, False)], world_size=2, timeout=300)
    records = read_log(tmp_path / "dense_aux" / "log.jsonl")
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2]
    assert (tmp_path / "dense_aux" / "model" / "model.safetensors").is_file()
