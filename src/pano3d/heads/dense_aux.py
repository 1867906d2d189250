"""Optional dense read-outs of the mask features, for auxiliary losses and feature probes.

Not part of the paper's head (off by default, `HeadConfig.dense_aux = False`). A small model
trained from scratch has no pretrained features for the mask decoder to read; supervising the mask
features M_i per pixel first (class against the same text matrix C as the queries, and an instance
embedding) gives the decoder features worth attending to. At inference the read-outs are unused
(the masks still come from the queries), except as a diagnostic.

    aux = DenseAuxHead(mask_dim=64, text_dim=384, embed_dim=16)
    class_logits, embeddings, log_depth = aux(mask_features, class_embeddings)
    # (B, N, h4, w4, C), (B, N, h4, w4, 16), (B, N, h4, w4)
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class DenseAuxHead(nn.Module):
    """M (B, N, h4, w4, mask_dim), C (num_classes, text_dim) -> per-pixel class logits
    (B, N, h4, w4, num_classes) by scaled cosine similarity, instance embeddings
    (B, N, h4, w4, embed_dim) and log depth (B, N, h4, w4) (up to a per-image scale)."""

    def __init__(self, mask_dim: int, text_dim: int, embed_dim: int = 16) -> None:
        super().__init__()
        self.text_projection = nn.Linear(mask_dim, text_dim)
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))
        self.instance_projection = nn.Linear(mask_dim, embed_dim)
        self.depth_projection = nn.Linear(mask_dim, 1)

    def forward(
        self, mask_features: torch.Tensor, class_embeddings: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        projected = F.normalize(self.text_projection(mask_features), dim=-1)
        class_logits = self.logit_scale.exp() * projected @ class_embeddings.T.to(projected.dtype)
        log_depth = self.depth_projection(mask_features).squeeze(-1)
        return class_logits, self.instance_projection(mask_features), log_depth
