from pathlib import Path

import pytest

from pano3d.config import apply_overrides, from_dict, load_config
from pano3d.errors import UserError
from pano3d.train.config import TrainConfig
from pano3d.train.tasks import build_task
from pano3d.train.toy_task import ToyConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_tiny_recipe_loads_and_builds_its_task():
    cfg = load_config(TrainConfig, CONFIGS / "tiny.yaml")
    task = build_task(cfg.task)
    assert isinstance(task.config, ToyConfig) and task.config.dropout == 0.1


def test_unknown_keys_are_named_with_allowed_keys():
    with pytest.raises(UserError, match=r"unknown config key 'warmup' in 'schedule'; allowed keys: decay_at"):
        from_dict(TrainConfig, {"schedule": {"warmup": 10}})
    expected = r"unknown config key 'optim.lrr'; allowed keys: betas, clip_per_group, eps"
    with pytest.raises(UserError, match=expected):
        apply_overrides(TrainConfig(), ["optim.lrr=1"])


def test_bad_values_name_the_key():
    with pytest.raises(UserError, match="'schedule.decay_at'"):
        apply_overrides(TrainConfig(), ["schedule.decay_at=[0.9, 0.3]"])
    with pytest.raises(UserError, match="'precision'.*allowed values: 'auto', 'bf16', 'fp32'"):
        apply_overrides(TrainConfig(), ["precision=fp16"])
    with pytest.raises(UserError, match="'data.batch_size'"):
        apply_overrides(TrainConfig(), ["data.batch_size=0"])
    with pytest.raises(UserError, match="'device'"):
        apply_overrides(TrainConfig(), ["device=tpu"])


def test_task_options_are_validated_by_the_task():
    cfg = apply_overrides(TrainConfig(), ["task.options={hiden: 3}"])
    with pytest.raises(UserError, match=r"unknown config key 'hiden' in 'task.options'; allowed keys: "):
        build_task(cfg.task)
    with pytest.raises(UserError, match=r"'task.name'.*allowed values: 'toy', 'pano3d'"):
        apply_overrides(TrainConfig(), ["task.name=other"])


RECIPES = ["synth_small_stage1", "synth_small_stage2", "paper_must3r_scannet", "paper_pi3_scannetpp"]


@pytest.mark.parametrize("name", RECIPES)
def test_pano3d_recipes_are_valid_train_configs(name):
    cfg = load_config(TrainConfig, CONFIGS / f"{name}.yaml")
    assert cfg.task.name == "pano3d" and cfg.optim.grad_clip == 1.0
    if name.startswith("paper"):
        assert cfg.schedule.warmup_steps == 3000 and cfg.data.batch_size == 1
        assert cfg.optim.groups["segmentation"].weight_decay == 0.05


@pytest.mark.parametrize("name", RECIPES)
def test_recipe_task_options_fit_the_pano3d_task_config(name):
    try:
        from pano3d.train.pano3d_task import Pano3DTaskConfig
    except ImportError as exc:  # the Pano3D task is written by another engineer
        pytest.skip(f"pano3d task not importable: {exc}")
    from pano3d.data.real import RealDataConfig

    options = dict(load_config(TrainConfig, CONFIGS / f"{name}.yaml").task.options)
    options.pop("init_from", None)  # names a run / weights folder that exists only after training
    task_options = from_dict(Pano3DTaskConfig, options, prefix="task.options")
    if name.startswith("paper"):
        real = task_options.real_data
        assert isinstance(real, RealDataConfig)
        assert real.num_frames == 15 and real.max_stride == 4 and real.min_stride == 1


def test_overrides_set_valid_keys_missing_from_the_file_and_list_every_valid_key():
    cfg = load_config(TrainConfig, CONFIGS / "paper_pi3_scannetpp.yaml")
    cfg.task.options["real_data"].pop("scannetpp")  # as a recipe that leaves the section out
    cfg.task.options.pop("real_val_data")
    changed = apply_overrides(cfg, [
        "task.options.real_data.scannetpp.layout=nerfstudio", "task.options.real_val_data.root=/data/val",
        "task.options.model_overrides.head.num_queries=7", "optim.groups.encoder.lr=3e-4", "optim.lr=3e-4",
    ])  # fmt: skip
    options = changed.task.options
    assert options["real_data"]["scannetpp"] == {"layout": "nerfstudio"}
    assert options["real_val_data"] == {"root": "/data/val"}
    assert options["model_overrides"]["head"] == {"num_queries": 7}
    assert changed.optim.groups["encoder"].lr == 3e-4 and changed.optim.lr == 3e-4  # YAML 1.1 `3e-4`
    every_key = r"'task.options.real_data.scannetpp.layot'; allowed keys: depth_scale, device, frame_step, "
    with pytest.raises(UserError, match=every_key + r"layout, semantics_root$"):
        apply_overrides(cfg, ["task.options.real_data.scannetpp.layot=panst3r"])
    with pytest.raises(UserError, match=r"'task.options.stages'; allowed keys: .*init_from, .*real_val_data"):
        apply_overrides(cfg, ["task.options.stages=joint"])
    with pytest.raises(UserError, match=r"'task.options.model_overrides.head.queries'; allowed keys: .*num_"):
        apply_overrides(cfg, ["task.options.model_overrides.head.queries=3"])
    with pytest.raises(UserError, match="'steps' holds a value, not a section"):
        apply_overrides(cfg, ["steps.x=1"])


@pytest.mark.parametrize("name", ["paper_must3r_scannet", "paper_pi3_scannetpp"])
def test_paper_recipes_validate_on_their_val_split_and_name_their_layout(name):
    options = load_config(TrainConfig, CONFIGS / f"{name}.yaml").task.options
    train, val = options["real_data"], options["real_val_data"]
    assert train["dataset"] == val["dataset"] and train["root"] == val["root"]
    assert "train" in train["split_file"] and "val" in val["split_file"]
    if train["dataset"] == "scannetpp":
        assert train["scannetpp"]["layout"] == val["scannetpp"]["layout"] == "panst3r"
