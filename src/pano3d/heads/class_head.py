"""Class logits of the object queries.

`TextClassHead` (the paper): queries are projected into a text-embedding space and compared by
cosine similarity with a frozen, L2-normalised class matrix C (num_classes, text_dim), scaled by a
learnable temperature (CLIP / PanSt3R style); a learnable no-object logit is appended. Swapping C
at inference (`set_class_embeddings`) gives open-vocabulary classification.

`DenseClassHead` (ablation): a learnable linear layer to num_classes + 1 logits.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def placeholder_class_embeddings(num_classes: int, text_dim: int) -> torch.Tensor:
    """Deterministic random unit rows (num_classes, text_dim), independent of the global RNG.

    A fresh model holds these until real text embeddings are set; they only need to be distinct.
    """
    generator = torch.Generator().manual_seed(num_classes * 100003 + text_dim)
    return F.normalize(torch.randn(num_classes, text_dim, generator=generator), dim=-1)


class TextClassHead(nn.Module):
    """queries (B, K, hidden_dim) -> class logits (B, K, C + 1), query embeddings (B, K, text_dim).

    The last logit is no-object. The class matrix lives in the buffer `class_embeddings`, so a
    saved model carries it; it is never trained.
    """

    def __init__(
        self, hidden_dim: int, text_dim: int, num_classes: int, logit_scale_init: float = math.log(1 / 0.07)
    ) -> None:
        super().__init__()
        self.query_projection = nn.Linear(hidden_dim, text_dim)
        self.logit_scale = nn.Parameter(torch.tensor(float(logit_scale_init)))
        self.no_object_logit = nn.Parameter(torch.zeros(()))
        self.register_buffer("class_embeddings", placeholder_class_embeddings(num_classes, text_dim))

    @property
    def num_classes(self) -> int:
        return self.class_embeddings.shape[0]

    def set_class_embeddings(self, embeddings: torch.Tensor) -> None:
        """Replace C with `embeddings` (C', text_dim); rows are L2-normalised here."""
        if embeddings.ndim != 2 or embeddings.shape[1] != self.class_embeddings.shape[1]:
            raise ValueError(
                f"class embeddings must be (num_classes, {self.class_embeddings.shape[1]}), "
                f"got {tuple(embeddings.shape)}"
            )
        if embeddings.shape[0] < 1:
            raise ValueError("class embeddings need at least one class")
        ref = self.class_embeddings
        self.class_embeddings = F.normalize(embeddings.detach().to(ref.device, ref.dtype), dim=-1)

    def forward(self, queries: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        query_embeddings = self.query_projection(queries)
        cosine = F.normalize(query_embeddings, dim=-1) @ self.class_embeddings.T
        logits = self.logit_scale.exp() * cosine
        no_object = self.no_object_logit.expand(*logits.shape[:-1], 1)
        return torch.cat((logits, no_object), dim=-1), query_embeddings


class DenseClassHead(nn.Module):
    """queries (B, K, hidden_dim) -> class logits (B, K, C + 1), None (no text space)."""

    def __init__(self, hidden_dim: int, num_classes: int) -> None:
        super().__init__()
        self.class_embed = nn.Linear(hidden_dim, num_classes + 1)

    @property
    def num_classes(self) -> int:
        return self.class_embed.out_features - 1

    def forward(self, queries: torch.Tensor) -> tuple[torch.Tensor, None]:
        return self.class_embed(queries), None
