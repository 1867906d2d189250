"""Every training config under configs/ loads and builds its task (weights it names may be absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pano3d.config import apply_overrides, load_config
from pano3d.errors import UserError
from pano3d.train.config import TrainConfig
from pano3d.train.tasks import build_task

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.yaml"))
MISSING_WEIGHTS = "is neither a model folder nor a known model name"


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.relative_to(p.parents[1])))
def test_config_loads_and_builds_its_task(path):
    cfg = load_config(TrainConfig, path)
    try:
        build_task(cfg.task)
    except UserError as error:  # a paper config names official weights a user supplies
        assert MISSING_WEIGHTS in str(error), error


def test_ablation_replicate_overrides_exist_in_the_v2_config():
    """training/ablations/run.sh sets these for seed k; each must be a key of the config."""
    path = next(p for p in CONFIGS if p.name == "v2_base.yaml")
    overrides = [
        "seed=1",
        "task.options.sampler.seed=1",
        "task.options.transform.seed=1",
        "task.options.data_seed_offset=1",
        "task.options.pool.order_seed=1",
    ]
    cfg = apply_overrides(load_config(TrainConfig, path), overrides)
    task = build_task(cfg.task)
    options = task.config
    assert (options.sampler.seed, options.transform.seed, options.data_seed_offset) == (1, 1, 1)
    assert options.pool.order_seed == 1
    script = (path.parents[2] / "training" / "ablations" / "run.sh").read_text()
    assert all(o.split("=")[0] in script for o in overrides[1:])
