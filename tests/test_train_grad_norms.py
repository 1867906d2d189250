import math

import pytest
import torch

from pano3d.train.grad_norms import per_loss_grad_norms


def test_matches_manual_gradients_and_leaves_graph_usable():
    torch.manual_seed(0)
    shared = torch.nn.Linear(3, 3)
    x = torch.randn(5, 3)
    features = shared(x)
    losses = {"geometry": features.pow(2).mean(), "semantic": 10 * features.sum()}
    norms = per_loss_grad_norms(losses, list(shared.parameters()))
    for name, loss in losses.items():
        grads = torch.autograd.grad(loss, list(shared.parameters()), retain_graph=True)
        expected = math.sqrt(sum(float(g.pow(2).sum()) for g in grads))
        assert norms[name] == pytest.approx(expected, rel=1e-6)
    assert shared.weight.grad is None  # .grad untouched
    (losses["geometry"] + losses["semantic"]).backward()  # graph retained
    assert shared.weight.grad is not None


def test_unreached_parameters_and_constant_losses_give_zero():
    a, b = torch.nn.Parameter(torch.ones(2)), torch.nn.Parameter(torch.ones(2))
    norms = per_loss_grad_norms({"only_a": (3 * a).sum(), "const": torch.tensor(1.0)}, [a, b])
    assert norms["only_a"] == pytest.approx(3 * math.sqrt(2))
    assert norms["const"] == 0.0
