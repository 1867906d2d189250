"""Numerics: non-finite values are detected and reported, degenerate geometry never crashes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import safetensors.torch
import torch

from pano3d.errors import NonFiniteError, UserError
from pano3d.train.checkpoint import latest_checkpoint
from pano3d.train.toy_task import ToyConfig, ToyTask
from pano3d.train.trainer import Trainer
from support.train_support import toy_config


class NaNAtSteps(ToyTask):
    """The toy task with a NaN loss injected at the given steps (a diverging batch)."""

    def __init__(self, steps: set[int]) -> None:
        super().__init__(ToyConfig(num_samples=40, hidden=16, dropout=0.2))
        self.nan_steps = steps

    def training_step(self, model, batch, step):
        out = super().training_step(model, batch, step)
        if step in self.nan_steps:
            out.losses["semantic"] = out.losses["semantic"] * float("nan")
            out.loss = out.losses["geometry"] + out.losses["semantic"]
        return out


def _all_finite(path) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in safetensors.torch.load_file(str(path)).values())


def _events(run_dir, name):
    lines = (run_dir / "log.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r.get("event") == name]


def test_nonfinite_stop_is_the_default_and_names_the_step(tmp_path):
    cfg = toy_config(tmp_path / "r", steps=30)
    assert cfg.nonfinite == "stop"
    with pytest.raises(NonFiniteError, match=r"step 12 .*semantic.*nonfinite=skip"):
        Trainer(cfg, task=NaNAtSteps({12})).fit()
    checkpoint = latest_checkpoint(tmp_path / "r")
    assert checkpoint.name == "step-00000010"  # the last finite model is kept, nothing after it
    assert _all_finite(checkpoint / "model.safetensors")
    assert not (tmp_path / "r" / "model.safetensors").exists()


def test_nonfinite_skip_drops_the_updates_and_finishes_with_a_finite_model(tmp_path):
    cfg = toy_config(tmp_path / "r", steps=20, nonfinite="skip")
    result = Trainer(cfg, task=NaNAtSteps({3, 4, 11})).fit()
    assert result.state.step == 20
    assert _all_finite(result.export_path)
    skipped = _events(tmp_path / "r", "nonfinite_skipped")
    assert [r["step"] for r in skipped] == [3, 4, 11]
    assert [r["in_a_row"] for r in skipped] == [1, 2, 1]
    for record in map(json.loads, (tmp_path / "r" / "log.jsonl").read_text().splitlines()):
        if "grad_norm" in record and record.get("kind", "train") == "train":
            assert math.isfinite(record["grad_norm"])


def test_nonfinite_skip_without_nan_is_identical_to_stop(tmp_path):
    a = Trainer(toy_config(tmp_path / "a", steps=8), task=NaNAtSteps(set())).fit()
    b = Trainer(toy_config(tmp_path / "b", steps=8, nonfinite="skip"), task=NaNAtSteps(set())).fit()
    wa, wb = (safetensors.torch.load_file(str(r.export_path)) for r in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_nonfinite_skip_stops_after_too_many_in_a_row(tmp_path):
    cfg = toy_config(tmp_path / "r", steps=30, nonfinite="skip", nonfinite_max_skips=3)
    with pytest.raises(NonFiniteError, match="3 steps in a row"):
        Trainer(cfg, task=NaNAtSteps(set(range(12, 30)))).fit()
    assert _all_finite(latest_checkpoint(tmp_path / "r") / "model.safetensors")


def test_nonfinite_max_skips_is_validated(tmp_path):
    with pytest.raises(UserError, match="nonfinite_max_skips"):
        toy_config(tmp_path / "r", nonfinite_max_skips=0).validate()


# ------------------------------------------------------------------------------------ matcher


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_solve_assignment_rejects_non_finite_costs(bad):
    from pano3d.losses.matcher import solve_assignment

    cost = torch.rand(4, 3)
    cost[1, 2] = bad
    with pytest.raises(NonFiniteError, match="matching cost"):
        solve_assignment(cost)


# ------------------------------------------------------------------------------------ geometry


def _pinhole(depth: np.ndarray, focal: float = 40.0) -> torch.Tensor:
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - w / 2) / focal * depth
    y = (v - h / 2) / focal * depth
    return torch.from_numpy(np.stack([x, y, depth], -1)).float()


def _degenerate_cases():
    h, w = 12, 16
    flat = _pinhole(np.full((h, w), 2.0))  # every point at the same depth (a wall facing the camera)
    same = torch.ones(h, w, 3)  # every pixel on one 3D point
    nan = torch.full((h, w, 3), float("nan"))
    half_nan = flat.clone()
    half_nan[: h // 2] = float("nan")
    zeros = torch.zeros(h, w, 3)
    conf_one = torch.ones(h, w)  # weight conf - 1 = 0 everywhere: zero confidence
    conf = torch.full((h, w), 3.0)
    return {
        "same-depth": (flat, flat + 1.0, conf),
        "all-points-identical": (same, same, conf),
        "zero-confidence": (flat, flat, conf_one),
        "all-nan": (nan, nan, conf),
        "half-nan": (half_nan, half_nan, conf),
        "nan-confidence": (flat, flat, torch.full((h, w), float("nan"))),
        "all-zero": (zeros, zeros, conf),
    }


@pytest.mark.parametrize("name", sorted(_degenerate_cases()))
def test_camera_recovery_survives_degenerate_pointmaps(name):
    from pano3d.geometry.cameras import camera_poses_from_pointmaps, rigid_registration
    from pano3d.inference.chunks import cameras_from_geometry

    local, world, conf = _degenerate_cases()[name]
    frames = (local[None].repeat(2, 1, 1, 1), world[None].repeat(2, 1, 1, 1), conf[None].repeat(2, 1, 1))
    intrinsics, poses = cameras_from_geometry(*frames)  # what predict runs
    focal = intrinsics[:, 0, 0]
    assert torch.isfinite(intrinsics).all() and (focal > 0).all()
    torch.testing.assert_close(poses, camera_poses_from_pointmaps(*frames))
    assert poses.shape == (2, 4, 4) and torch.isfinite(poses).all()
    rotation = poses[:, :3, :3]
    torch.testing.assert_close(rotation @ rotation.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-4,
                               rtol=0)  # fmt: skip
    *_, degenerate = rigid_registration(frames[0].reshape(2, -1, 3), frames[1].reshape(2, -1, 3),
                                        return_degenerate=True)  # fmt: skip
    assert degenerate.shape == (2,)
    if name == "same-depth":  # a plane still fixes the rigid motion: pure translation by (1, 1, 1)
        torch.testing.assert_close(poses[0, :3, 3], torch.ones(3), atol=1e-3, rtol=0)


@pytest.mark.parametrize("name", sorted(_degenerate_cases()))
def test_alignment_survives_degenerate_point_sets(name):
    from pano3d.geometry.alignment import umeyama_alignment

    local, world, conf = _degenerate_cases()[name]
    sim = umeyama_alignment(
        local.reshape(-1, 3).numpy(), world.reshape(-1, 3).numpy(), conf.reshape(-1).numpy()
    )
    assert np.isfinite(sim.matrix()).all() and sim.scale > 0
    if name in ("all-points-identical", "all-nan", "all-zero", "nan-confidence"):
        assert sim.degenerate


# ------------------------------------------------------------------------------------ inference


def test_postprocess_rejects_non_finite_model_outputs_and_drops_non_finite_points():
    from pano3d.inference.postprocess import ModelOutputs, build_prediction

    n, h, w, k, c = 2, 8, 8, 3, 2
    images = np.zeros((n, h, w, 3), np.uint8)

    def outputs(**change):
        base = dict(
            points=torch.rand(n, h, w, 3), conf=torch.full((n, h, w), 3.0),
            camera_poses=torch.eye(4).expand(n, 4, 4).clone(),
            intrinsics=torch.eye(3).expand(n, 3, 3).clone(),
            class_logits=torch.randn(k, c + 1), mask_logits=torch.randn(k, n, h, w).half(),
            query_embeddings=None, logit_scale=None,
        )  # fmt: skip
        base.update(change)
        return ModelOutputs(**base)

    names, things = ["a", "b"], np.array([True, False])
    logits = torch.randn(k, c + 1)
    logits[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="class logits"):
        build_prediction(outputs(class_logits=logits), images, ["0", "1"], names, things)
    with pytest.raises(NonFiniteError, match="no finite 3D point"):
        build_prediction(
            outputs(points=torch.full((n, h, w, 3), float("inf"))), images, ["0", "1"], names, things
        )
    points = torch.rand(n, h, w, 3)
    points[0, 0, :3] = float("nan")
    prediction = build_prediction(outputs(points=points), images, ["0", "1"], names, things)
    assert np.isfinite(prediction.points).all()
    assert (prediction.confidence[0, 0, :3] == 0).all()
    assert any("non-finite" in note for note in prediction.notes)
