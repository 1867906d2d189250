"""Mlp: the in-place GELU of inference computes what the autograd path computes."""

import pytest
import torch
from torch import nn

from pano3d.layers.mlp import Mlp


@pytest.mark.parametrize("approximate", ["none", "tanh"])
def test_inference_path_equals_the_autograd_path(approximate):
    torch.manual_seed(0)
    mlp = Mlp(32, 64)
    mlp.act = nn.GELU(approximate=approximate)
    x = torch.randn(3, 5, 32, requires_grad=True)
    want = mlp(x)
    want.sum().backward()  # the autograd path still back-propagates
    assert x.grad is not None
    with torch.inference_mode():
        got = mlp(x.detach())
    with torch.no_grad():
        also = mlp(x)
    assert torch.equal(got, want.detach()) and torch.equal(also, want.detach())


def test_a_replaced_activation_is_respected():
    torch.manual_seed(0)
    mlp = Mlp(8, 16)
    mlp.act = nn.ReLU()
    x = torch.randn(4, 8)
    with torch.inference_mode():
        assert torch.equal(mlp(x), mlp.fc2(torch.relu(mlp.fc1(x))))
