"""Per-loss gradient norms on a shared set of parameters (e.g. the geometry decoder).

This shows how strongly each objective pulls on shared weights: the paper measured the semantic
gradient on the shared decoder at about 10× the geometric one.
"""

from __future__ import annotations

import math

import torch


def per_loss_grad_norms(
    losses: dict[str, torch.Tensor], params: list[torch.nn.Parameter]
) -> dict[str, float]:
    """L2 norm of d(loss)/d(params) for each named scalar loss, without touching `.grad`.

    losses: name -> scalar tensor (still attached to the graph); params: the shared parameters.
    Uses `torch.autograd.grad(retain_graph=True)` so the caller can still call `backward()`.
    Parameters a loss does not reach count as zero gradient; a loss with no graph gives 0.0.
    """
    params = [p for p in params if p.requires_grad]
    norms = {}
    for name, loss in losses.items():
        if not loss.requires_grad or not params:
            norms[name] = 0.0
            continue
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        total = sum(float(g.detach().float().pow(2).sum()) for g in grads if g is not None)
        norms[name] = math.sqrt(total)
    return norms
