"""Joint objective of Pano3D: L_total = lambda_geo * L_geo + L_sem.

The paper's Eq. 3 writes L_total = L_geo + lambda * L_sem, but its Sec. 4.1 ("the geometric
reconstruction loss is weighted by a factor of 10 relative to the segmentation loss") and the loss
balancing ablation (lambda_geo = 10 x lambda_sem) put the factor on geometry; we follow Sec. 4.1.
"""

from __future__ import annotations

import torch


def total_loss(geo: torch.Tensor, sem: torch.Tensor, lambda_geo: float = 10.0) -> torch.Tensor:
    """lambda_geo * geo + sem for two scalar losses."""
    return lambda_geo * geo + sem
