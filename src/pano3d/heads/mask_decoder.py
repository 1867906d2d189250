"""Mask2Former transformer decoder extended to sequences (ODIN / PanSt3R style).

K learnable object queries cross-attend to the bridge tokens G of *all* N frames at once (one
query = one instance across the whole sequence), then self-attend, then pass an FFN; every
sub-layer is post-norm as in Mask2Former. A prediction is made before the first layer and after
every layer (deep supervision): masks are the dot product of the mask-embedded queries with the
mask features M_i of every frame, at 4x the patch grid. The next layer's cross-attention is
masked to where the previous prediction, resized to the patch grid, has sigmoid >= 0.5.

Sub-module names follow Mask2Former's `MultiScaleMaskedTransformerDecoder`
(`transformer_cross_attention_layers.{i}.multihead_attn`, `transformer_ffn_layers.{i}.linear1`,
`query_feat`, `query_embed`, `decoder_norm`, `mask_embed.layers.{j}`, ...) so its COCO weights map
one to one (see `pano3d.model.mask2former_init`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.heads.position import sine_position_encoding


@dataclass
class SegmentationOutput:
    """Predictions of the mask decoder for B sequences of N frames and K queries.

    class_logits:     (B, K, C + 1), the last logit is no-object.
    mask_logits:      (B, K, N, h4, w4) with (h4, w4) = 4x the patch grid.
    aux:              [(class_logits, mask_logits)] of the earlier predictions, the one made before
                      the first layer first (L entries for L layers; empty in eval mode unless
                      asked for, see `MaskDecoder.forward`).
    queries:          (B, K, D) final query state (what the online model carries between phases).
    query_embeddings: (B, K, D_text) queries projected into the text space (None for a dense head).
    dense_class_logits / dense_embeddings / dense_log_depth: (B, N, h4, w4, C) / (B, N, h4, w4, E) /
                      (B, N, h4, w4) per-pixel read-outs of the mask features (training mode with
                      `HeadConfig.dense_aux` only).
    """

    class_logits: torch.Tensor
    mask_logits: torch.Tensor
    aux: list[tuple[torch.Tensor, torch.Tensor]] = field(default_factory=list)
    queries: torch.Tensor | None = None
    query_embeddings: torch.Tensor | None = None
    dense_class_logits: torch.Tensor | None = None
    dense_embeddings: torch.Tensor | None = None
    dense_log_depth: torch.Tensor | None = None


def xavier_init_matrices(module: nn.Module) -> None:
    """Mask2Former's init of its decoder layers: Xavier-uniform for every weight matrix."""
    for p in module.parameters():
        if p.dim() > 1:
            nn.init.xavier_uniform_(p)


class CrossAttentionLayer(nn.Module):
    """queries (B, K, D) attend to memory (B, T, D); post-norm residual."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.multihead_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        xavier_init_matrices(self)

    def forward(
        self,
        queries: torch.Tensor,
        query_pos: torch.Tensor,
        keys: torch.Tensor,
        values: torch.Tensor,
        blocked: torch.Tensor | None,
    ) -> torch.Tensor:
        """blocked: (B * heads, K, T) bool, True = may not attend (nn.MultiheadAttention convention)."""
        out = self.multihead_attn(queries + query_pos, keys, values, attn_mask=blocked, need_weights=False)[0]
        return self.norm(queries + out)


class SelfAttentionLayer(nn.Module):
    """queries (B, K, D) attend to each other; post-norm residual."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        xavier_init_matrices(self)

    def forward(self, queries: torch.Tensor, query_pos: torch.Tensor) -> torch.Tensor:
        q = queries + query_pos
        return self.norm(queries + self.self_attn(q, q, queries, need_weights=False)[0])


class FFNLayer(nn.Module):
    """(B, K, D) -> (B, K, D): linear, ReLU, linear; post-norm residual."""

    def __init__(self, dim: int, ffn_dim: int) -> None:
        super().__init__()
        self.linear1 = nn.Linear(dim, ffn_dim)
        self.linear2 = nn.Linear(ffn_dim, dim)
        self.norm = nn.LayerNorm(dim)
        xavier_init_matrices(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.linear2(F.relu(self.linear1(x))))


class MaskEmbedMlp(nn.Module):
    """(..., D) -> (..., mask_dim) through three linear layers with ReLU in between."""

    def __init__(self, dim: int, mask_dim: int, num_layers: int = 3) -> None:
        super().__init__()
        dims = [dim] * num_layers + [mask_dim]
        self.layers = nn.ModuleList(nn.Linear(dims[i], dims[i + 1]) for i in range(num_layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = F.relu(x)
        return x


def attention_block_mask(mask_logits: torch.Tensor, grid: tuple[int, int], num_heads: int) -> torch.Tensor:
    """Mask2Former's attention mask from a prediction, for all frames at once.

    mask_logits (B, K, N, h4, w4) -> (B * heads, K, N * h * w) bool, True = blocked. A token is
    blocked where the prediction, bilinearly resized to the patch grid (h, w), has sigmoid < 0.5;
    a query whose row would be fully blocked may attend everywhere instead. No gradient.
    """
    B, K, N = mask_logits.shape[:3]
    small = F.interpolate(mask_logits.detach().flatten(1, 2), size=grid, mode="bilinear", align_corners=False)
    blocked = (small.sigmoid() < 0.5).reshape(B, K, N * grid[0] * grid[1])
    blocked = blocked & ~blocked.all(dim=-1, keepdim=True)
    return blocked.repeat_interleave(num_heads, dim=0)


class MaskDecoder(nn.Module):
    """G (B, N, h, w, D), M (B, N, h4, w4, mask_dim) [, initial queries (B, K, D)] -> SegmentationOutput.

    class_head: a module mapping normalised queries (B, K, D) to (class logits, query embeddings),
                e.g. `TextClassHead` or `DenseClassHead`.
    """

    def __init__(
        self,
        hidden_dim: int,
        mask_dim: int,
        num_heads: int,
        ffn_dim: int,
        num_layers: int,
        num_queries: int,
        class_head: nn.Module,
        frame_embedding: bool = False,
        max_frames: int = 256,
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.num_layers = num_layers
        self.transformer_cross_attention_layers = nn.ModuleList(
            CrossAttentionLayer(hidden_dim, num_heads) for _ in range(num_layers)
        )
        self.transformer_self_attention_layers = nn.ModuleList(
            SelfAttentionLayer(hidden_dim, num_heads) for _ in range(num_layers)
        )
        self.transformer_ffn_layers = nn.ModuleList(FFNLayer(hidden_dim, ffn_dim) for _ in range(num_layers))
        self.decoder_norm = nn.LayerNorm(hidden_dim)
        self.query_feat = nn.Embedding(num_queries, hidden_dim)
        self.query_embed = nn.Embedding(num_queries, hidden_dim)
        self.level_embed = nn.Embedding(1, hidden_dim)  # one feature level: the patch grid
        self.frame_embed = nn.Embedding(max_frames, hidden_dim) if frame_embedding else None
        self.mask_embed = MaskEmbedMlp(hidden_dim, mask_dim)
        self.class_head = class_head

    @property
    def num_queries(self) -> int:
        return self.query_feat.num_embeddings

    def _memory(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """G (B, N, h, w, D) -> keys, values (B, N * h * w, D); keys carry the positional encoding."""
        B, N, h, w, D = tokens.shape
        values = tokens + self.level_embed.weight[0]
        if self.frame_embed is not None:
            if N > self.frame_embed.num_embeddings:
                raise ValueError(
                    f"{N} frames exceed the frame embedding size {self.frame_embed.num_embeddings}"
                )
            values = values + self.frame_embed.weight[:N, None, None, :]
        values = values.reshape(B, N * h * w, D)
        pos = sine_position_encoding(h, w, D, device=tokens.device, dtype=tokens.dtype).repeat(N, 1)
        return values + pos, values

    def _predict(
        self, state: torch.Tensor, mask_features: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """state (B, K, D) -> class logits (B, K, C + 1), mask logits (B, K, N, h4, w4), embeddings."""
        normed = self.decoder_norm(state)
        class_logits, query_embeddings = self.class_head(normed)
        B, N, h4, w4, channels = mask_features.shape
        # (B, K, C) @ (B, C, N*h4*w4): a transposed view, so M is never copied
        pixels = mask_features.reshape(B, N * h4 * w4, channels).transpose(1, 2)
        mask_logits = torch.matmul(self.mask_embed(normed), pixels).reshape(B, -1, N, h4, w4)
        return class_logits, mask_logits, query_embeddings

    def forward(
        self,
        tokens: torch.Tensor,
        mask_features: torch.Tensor,
        queries: torch.Tensor | None = None,
        keep_aux: bool | None = None,
    ) -> SegmentationOutput:
        """queries: initial query state (B, K, D); None starts from the learned `query_feat`.
        keep_aux: keep the L earlier predictions in `aux` (default: in training mode only, since each
        one holds B x K x N x h4 x w4 mask logits).
        """
        keep_aux = self.training if keep_aux is None else keep_aux
        B, N, h, w, _ = tokens.shape
        if mask_features.shape[:2] != (B, N):
            raise ValueError(
                f"mask features {tuple(mask_features.shape)} do not match tokens {tuple(tokens.shape)}"
            )
        keys, values = self._memory(tokens)
        query_pos = self.query_embed.weight.unsqueeze(0).expand(B, -1, -1)
        if queries is None:
            state = self.query_feat.weight.unsqueeze(0).expand(B, -1, -1)
        else:
            if queries.shape != query_pos.shape:
                raise ValueError(
                    f"initial queries must be {tuple(query_pos.shape)}, got {tuple(queries.shape)}"
                )
            state = queries
        class_logits, mask_logits, query_embeddings = self._predict(state, mask_features)
        aux: list[tuple[torch.Tensor, torch.Tensor]] = []
        for i in range(self.num_layers):
            if keep_aux:
                aux.append((class_logits, mask_logits))
            blocked = attention_block_mask(mask_logits, (h, w), self.num_heads)
            state = self.transformer_cross_attention_layers[i](state, query_pos, keys, values, blocked)
            state = self.transformer_self_attention_layers[i](state, query_pos)
            state = self.transformer_ffn_layers[i](state)
            class_logits, mask_logits, query_embeddings = self._predict(state, mask_features)
        return SegmentationOutput(
            class_logits=class_logits,
            mask_logits=mask_logits,
            aux=aux,
            queries=state,
            query_embeddings=query_embeddings,
        )
