"""The Pano3D training task: a short seeded run of the tiny model lowers both losses markedly."""

from __future__ import annotations

import math

import pytest
import torch

from pano3d.layers import efficientnet_lite
from pano3d.train.config import TrainConfig
from pano3d.train.logging import read_log
from pano3d.train.trainer import Trainer


def _config(tmp_path, stage: str, steps: int, **options) -> TrainConfig:
    data = {"scenes": 2, "frames": 8, "size": [64, 64], "workers": 1}
    task_options = {
        "stage": stage,
        "model": "tiny",
        "text_encoder": "hash:32",
        "train_data": {"root": str(tmp_path / "train"), "seed": 5, **data},
        "val_data": {"root": str(tmp_path / "val"), "seed": 6, **{**data, "scenes": 1}},
        "sampler": {"num_frames": 4, "min_stride": 1, "max_stride": 2},
        "transform": {"size": [64, 64], "jitter": None},
        "losses": {"set_criterion": {"num_points": 512, "match_num_points": 512},
                   "two_phase": {"num_update_views": 2}},
        **options,
    }  # fmt: skip
    return TrainConfig(
        run_dir=tmp_path / "run",
        steps=steps,
        seed=0,
        device="cpu",
        precision="fp32",
        threads=1,
        deterministic=True,
        task={"name": "pano3d", "options": task_options},
        optim={"lr": 3e-3},
        schedule={"warmup_steps": 2, "decay_at": [0.9], "decay_factor": 0.5},
        checkpoint={"every": 0},
        log={"every": 1, "progress": False, "tensorboard": False},
    )


def _mean(values):
    return sum(values) / len(values)


@pytest.mark.slow
def test_short_joint_run_lowers_both_losses(tmp_path):
    from pano3d.config import from_dict, to_dict

    cfg = from_dict(TrainConfig, to_dict(_config(tmp_path, "joint", steps=40)))
    result = Trainer(cfg).fit()
    records = [r for r in read_log(result.run_dir / "log.jsonl") if r.get("kind") == "train"]
    geometry = [r["loss_geometry"] for r in records]
    semantic = [r["loss_semantic"] for r in records]
    assert len(geometry) == 40 and all(math.isfinite(v) for v in geometry + semantic)
    assert _mean(geometry[-8:]) < 0.7 * _mean(geometry[:8]), geometry
    assert _mean(semantic[-8:]) < 0.7 * _mean(semantic[:8]), semantic
    assert (result.export_path / "config.json").is_file()  # a Pano3D model folder
    from pano3d.model import Pano3D

    assert Pano3D.from_pretrained(result.export_path).default_resolution == 64  # the training size


def test_geometry_stage_trains_no_head(tmp_path):
    from pano3d.config import from_dict, to_dict
    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    cfg = from_dict(TrainConfig, to_dict(_config(tmp_path, "geometry", steps=1)))
    task = Pano3DTask(from_dict(Pano3DTaskConfig, cfg.task.options))
    wrapper = task.build_model()
    trainable = [n for n, p in wrapper.named_parameters() if p.requires_grad]
    assert trainable and not any(n.startswith("model.head.") for n in trainable)
    assert not any(n.startswith("model.backbone.encoder.") for n in trainable)  # frozen by default


def test_init_from_keeps_the_head_only_when_its_config_matches(tmp_path):
    import torch

    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    options = {"model": "tiny", "text_encoder": "hash:32"}
    first = Pano3DTask(Pano3DTaskConfig(**options)).build_model().model
    folder = first.save_pretrained(tmp_path / "start")
    same = Pano3DTask(Pano3DTaskConfig(init_from=str(folder), **options)).build_model().model
    for name, value in first.state_dict().items():
        torch.testing.assert_close(same.state_dict()[name], value, rtol=0, atol=0)
    override = {"head": {"feature_mode": "E"}}
    task = Pano3DTask(Pano3DTaskConfig(init_from=str(folder), model_overrides=override, **options))
    changed = task.build_model().model
    assert changed.config.head.feature_mode == "E" and changed.head.bridge.feature_mode == "E"
    for name, value in first.backbone.state_dict().items():
        torch.testing.assert_close(changed.backbone.state_dict()[name], value, rtol=0, atol=0)
    # "matching": a head that adds the image branch keeps every trained tensor of the old head and
    # starts the branch's CNN from ImageNet
    override = {"head": {"image_backbone": "efficientnet_lite0"}}
    grow = Pano3DTaskConfig(init_from=str(folder), init_head="matching", model_overrides=override, **options)
    task = Pano3DTask(grow)
    grown = task.build_model().model
    for name, value in first.head.state_dict().items():
        torch.testing.assert_close(grown.head.state_dict()[name], value, rtol=0, atol=0)
    if efficientnet_lite.EfficientnetLite0ModelFile is not None:
        imagenet = efficientnet_lite.imagenet_lite0_state_dict()
        torch.testing.assert_close(grown.head.image_features.net.state_dict(), imagenet, rtol=0, atol=0)


def test_reset_confidence_restarts_a_floored_confidence_and_keeps_everything_else(tmp_path):
    import torch

    from pano3d.backbones.online.pointmap_head import LinearPointmapHead, postprocess_raw
    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    options = {"model": "tiny", "text_encoder": "hash:32"}
    first = Pano3DTask(Pano3DTaskConfig(**options)).build_model().model
    heads = [m for m in first.modules() if isinstance(m, LinearPointmapHead)]
    assert heads
    with torch.no_grad():
        for head in heads:  # a confidence trained to its floor: raw -> -30, C = 1
            head.proj.bias[6 * head.patch_size**2 :] = -30.0
    folder = first.save_pretrained(tmp_path / "floored")
    reset = Pano3DTask(Pano3DTaskConfig(init_from=str(folder), reset_confidence=True, **options))
    model = reset.build_model().model
    changed = {k for k, v in model.state_dict().items() if not torch.equal(v, first.state_dict()[k])}
    assert changed and all(k.endswith(("head_dec.proj.weight", "head_dec.proj.bias")) for k in changed)
    head = next(m for m in model.modules() if isinstance(m, LinearPointmapHead))
    raw = head(torch.randn(1, 4, head.proj.in_features), (2 * head.patch_size, 2 * head.patch_size))
    assert torch.equal(postprocess_raw(raw)["conf"], torch.full(raw.shape[:-1], 2.0))


@pytest.mark.slow
@pytest.mark.parametrize("encoder_only", [True, False])
def test_dense_stage_on_a_pool_lowers_the_dense_losses(tmp_path, encoder_only):
    from pano3d.config import from_dict, to_dict

    options = {
        "model_overrides": {"freeze_encoder": False, "head": {"stem_channels": 8, "dense_aux": True}},
        "dense_encoder_only": encoder_only,
        "pool": {"root": str(tmp_path / "pool"), "seed": 9, "frames": 4, "size": [64, 48],
                 "initial_scenes": 2, "scenes_per_item": 0.05, "window": 8},
        "sampler": {"num_frames": 2, "min_stride": 1, "max_stride": 2},
        "transform": {"size": [64, 48], "crop": "random", "jitter": None, "zoom": [1.0, 1.2], "hflip": 0.5},
        "losses": {"lambda_geo": 1.0, "dense_aux": {"depth_weight": 1.0}},
    }  # fmt: skip
    raw = to_dict(_config(tmp_path, "dense", steps=30, **options))
    raw["data"] = {"batch_size": 2, "shuffle": False}
    raw["optim"] = {"lr": 3e-3, "clip_per_group": True}
    cfg = from_dict(TrainConfig, raw)
    result = Trainer(cfg).fit()
    records = [r for r in read_log(result.run_dir / "log.jsonl") if r.get("kind") == "train"]
    dense_class = [r["loss_dense_class"] for r in records]
    assert len(dense_class) == 30
    assert _mean(dense_class[-6:]) < 0.8 * _mean(dense_class[:6]), dense_class
    assert ("loss_geometry" in records[-1]) is (not encoder_only)
    assert (result.export_path / "config.json").is_file()


def test_transform_applies_to_real_data_and_validation_is_the_fixed_part(tmp_path):
    from pano3d.data.synth.writer import generate_dataset
    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    generate_dataset(tmp_path, scenes=2, frames=4, size=(40, 30), layout="scannet", progress=False)
    real = {"dataset": "scannet", "root": str(tmp_path), "num_frames": 3, "max_stride": 1,
            "scannet": {"label_map_tsv": "scannetv2-labels.combined.tsv", "frame_step": 1}}  # fmt: skip
    transform = {"size": [32, 16], "crop": "random", "jitter": {"brightness": 0.5}}
    options = {"real_data": {**real, "split_file": "scannetv2_train.txt"}, "transform": transform,
               "real_val_data": {**real, "split_file": "scannetv2_val.txt"}}  # fmt: skip
    from pano3d.config import from_dict

    task = Pano3DTask(from_dict(Pano3DTaskConfig, options))
    train, val = task.build_dataset("train"), task.build_dataset("val")
    assert train[0]["images"].shape == val[0]["images"].shape == (3, 3, 16, 32)
    assert task.val_transform().crop == "center" and task.val_transform().jitter is None
    assert torch.equal(val[0]["images"], task.build_dataset("val")[0]["images"])  # deterministic
    assert val[0]["scene"] == "scene0001_00" and train[0]["scene"] == "scene0000_00"


def test_init_from_refuses_another_backbone_kind_unless_told_and_says_what_it_takes(tmp_path, capsys):
    from pano3d.config import from_dict
    from pano3d.errors import UserError
    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    def task(**options):
        base = {"text_encoder": "hash:32", "transform": {"size": [28, 28]}}
        return Pano3DTask(from_dict(Pano3DTaskConfig, {**base, **options}))

    folder = task(model="tiny_all_to_all").build_model().model.save_pretrained(tmp_path / "all_to_all")
    with pytest.raises(UserError, match=r"all-to-all \(Pi3\) backbone, but model 'tiny' is an online"):
        task(model="tiny", init_from=str(folder)).build_model()
    capsys.readouterr()
    model = task(model="tiny", init_from=str(folder), init_other_backbone=True).build_model().model
    assert model.config.backbone == "all_to_all"
    line = capsys.readouterr().err
    assert f"init_from {folder}: all_to_all backbone with the folder's sizes (enc " in line
    assert "patch 14" in line and "the preset 'tiny' has enc" in line
    with pytest.raises(UserError, match=r"transform.size \[30, 28\]: .* patch size 14 \(e.g. \[28, 28\]\)"):
        task(model="tiny_all_to_all", transform={"size": [30, 28]}).build_model()


def test_dense_read_outs_without_a_loss_weight_are_frozen():
    from pano3d.config import from_dict
    from pano3d.train.pano3d_task import Pano3DTask, Pano3DTaskConfig

    options = {"model": "tiny", "text_encoder": "hash:32", "model_overrides": {"head": {"dense_aux": True}}}
    for weights, frozen in (
        ({"class_weight": 1.0, "embed_weight": 1.0, "depth_weight": 0.0}, {"depth_projection"}),
        ({"class_weight": 0.0, "embed_weight": 1.0, "depth_weight": 1.0}, {"text_projection", "logit_scale"}),
        ({"class_weight": 1.0, "embed_weight": 1.0, "depth_weight": 1.0}, set()),
    ):
        config = from_dict(Pano3DTaskConfig, {**options, "losses": {"dense_aux": weights}})
        head = Pano3DTask(config).build_model().model.head.dense_aux
        got = {name.split(".")[0] for name, p in head.named_parameters() if not p.requires_grad}
        assert got == frozen, weights
