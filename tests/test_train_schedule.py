import pytest
import torch

from pano3d.train.config import ScheduleConfig
from pano3d.train.schedule import WarmupCosine, WarmupStepDecay, build_scheduler


def schedule_config(warmup: int, decay_at: list[float], factor: float) -> ScheduleConfig:
    return ScheduleConfig(warmup_steps=warmup, decay_at=decay_at, decay_factor=factor)


def test_warmup_is_linear_and_never_zero():
    schedule = WarmupStepDecay.from_config(schedule_config(4, [0.5], 0.1), 100)
    assert [schedule(s) for s in range(5)] == [0.25, 0.5, 0.75, 1.0, 1.0]


def test_decay_boundaries():
    schedule = WarmupStepDecay.from_config(
        ScheduleConfig(warmup_steps=10, decay_at=[0.3, 0.95], decay_factor=0.5), 1000
    )
    assert schedule.decay_steps == (300, 950)
    assert schedule(299) == 1.0
    assert schedule(300) == 0.5
    assert schedule(949) == 0.5
    assert schedule(950) == 0.25
    assert schedule(999) == 0.25


def test_paper_recipe_values():
    schedule = WarmupStepDecay.from_config(
        ScheduleConfig(warmup_steps=3000, decay_at=[0.3, 0.5, 0.7, 0.9, 0.95], decay_factor=0.5), 30_000
    )
    assert schedule(0) == pytest.approx(1 / 3000)
    assert schedule(2999) == 1.0
    assert schedule(8999) == 1.0 and schedule(9000) == 0.5
    assert schedule(28_500) == pytest.approx(0.5**5)


def test_no_warmup():
    schedule = WarmupStepDecay.from_config(schedule_config(0, [0.5], 0.1), 10)
    assert schedule(0) == 1.0 and schedule(5) == pytest.approx(0.1)


def test_scheduler_drives_optimizer_lr_and_round_trips():
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([{"params": [param], "lr": 0.2}])
    scheduler = build_scheduler(optimizer, schedule_config(2, [0.5], 0.5), 8)
    seen = []
    for _ in range(6):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert seen == pytest.approx([0.1, 0.2, 0.2, 0.2, 0.1, 0.1])
    state = scheduler.state_dict()
    fresh_opt = torch.optim.AdamW([{"params": [param], "lr": 0.2}])
    fresh = build_scheduler(fresh_opt, schedule_config(2, [0.5], 0.5), 8)
    fresh.load_state_dict(state)
    assert fresh.last_epoch == 6


def test_cosine_warms_up_then_falls_to_min_factor():
    factor = WarmupCosine(warmup_steps=10, total_steps=111, min_factor=0.1)  # 100 cosine steps
    assert factor(0) == pytest.approx(0.1) and factor(9) == pytest.approx(1.0)
    assert factor(10) == pytest.approx(1.0)
    assert factor(60) == pytest.approx(0.55)
    assert factor(110) == pytest.approx(0.1)
    values = [factor(s) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(values, values[1:]))


def test_cosine_from_config():
    params = [torch.nn.Parameter(torch.zeros(1))]
    opt = torch.optim.AdamW(params, lr=2.0)
    sched = build_scheduler(opt, ScheduleConfig(warmup_steps=0, kind="cosine", min_factor=0.0), total_steps=5)
    lrs = []
    for _ in range(5):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(2.0) and lrs[-1] == pytest.approx(0.0, abs=1e-9)
