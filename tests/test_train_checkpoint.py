import random

import numpy as np
import pytest
import torch

from pano3d.errors import UserError
from pano3d.train.checkpoint import (
    TrainState,
    capture_rng_state,
    checkpoint_dirs,
    latest_checkpoint,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)


def draw():
    return random.random(), float(np.random.rand()), float(torch.rand(()))


def test_rng_state_round_trip_through_weights_only_file(tmp_path):
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    np.random.randn()  # leaves a cached gaussian in numpy's state
    state = capture_rng_state()
    torch.save(state, tmp_path / "rng.pt")
    expected = draw()
    restore_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True))
    assert draw() == expected


def test_save_prunes_and_load_restores(tmp_path):
    model = torch.nn.Linear(3, 2)
    for step in (5, 10, 15):
        save_checkpoint(tmp_path, model, TrainState(step, 1, step % 4), {"note": step}, keep_last=2)
    assert [p.name for p in checkpoint_dirs(tmp_path)] == ["step-00000010", "step-00000015"]
    # a half-written folder from a kill is neither listed nor loaded
    (tmp_path / "checkpoints" / ".step-00000020.abc.partial").mkdir()
    assert latest_checkpoint(tmp_path).name == "step-00000015"
    fresh = torch.nn.Linear(3, 2)
    state, extra = load_checkpoint(latest_checkpoint(tmp_path), fresh)
    assert state == TrainState(15, 1, 3) and extra == {"note": 15}
    assert torch.equal(fresh.weight, model.weight)


def test_checkpoint_for_another_model_is_a_user_error(tmp_path):
    save_checkpoint(tmp_path, torch.nn.Linear(3, 2), TrainState(1), {}, keep_last=1)
    with pytest.raises(UserError, match="does not fit this model"):
        load_checkpoint(latest_checkpoint(tmp_path), torch.nn.Sequential(torch.nn.Linear(3, 2)))
    (latest_checkpoint(tmp_path) / "state.pt").unlink()
    with pytest.raises(UserError, match="incomplete"):
        load_checkpoint(latest_checkpoint(tmp_path), torch.nn.Linear(3, 2))
