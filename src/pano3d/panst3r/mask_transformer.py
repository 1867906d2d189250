"""PanSt3R mask transformer (Mask2Former-style, one feature level, all views jointly).

Memory: the stride-16 features of every view of a call, concatenated view after view, plus a
2-D sine position embedding per view and a level embedding. Learned queries (content + position)
go through `dec_layers` x [masked cross-attention -> self-attention -> FFN], post-norm, dropout 0.
A prediction head runs before layer 0 and after every layer: LayerNorm, then

* classes (sigmoid label mode): exp(cls_logit_scale) * cos(lang_embed(q), text embeddings);
* masks: mask_embed(q) (3-layer ReLU MLP) dotted with each view's mask features;
* the next layer's attention mask: mask logits bilinearly resized to the stride-16 grid, blocked
  where sigmoid < 0.5, repeated per head; rows blocking every key are unblocked (computed from
  the resized mask features, `MaskTransformer.attention_heads`).

State-dict keys equal the official `MaskTransformer`'s (`self_attn_layers.{i}.self_attn.*`,
`cross_attn_layers.{i}.multihead_attn.*`, `ffn_layers.{i}.linear{1,2}`, `decoder_norm`,
`query_feat`, `query_embed`, `level_embed`, `lang_embed`, `cls_logit_scale`, `mask_embed.layers.*`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.heads.mask_decoder import FFNLayer, MaskEmbedMlp


def sine_position_embedding(h: int, w: int, num_feats: int, device=None) -> torch.Tensor:
    """(h*w, 2*num_feats) normalised 2-D sine embedding, [y features | x features], row-major
    (DETR `PositionEmbeddingSine(normalize=True)`, temperature 10000, scale 2 pi)."""
    eps, scale = 1e-6, 2 * math.pi
    y = torch.arange(1, h + 1, dtype=torch.float32, device=device)[:, None].expand(h, w)
    x = torch.arange(1, w + 1, dtype=torch.float32, device=device)[None, :].expand(h, w)
    y = y / (h + eps) * scale
    x = x / (w + eps) * scale
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=device)
    dim_t = 10000 ** (2 * (dim_t // 2) / num_feats)

    def embed(v: torch.Tensor) -> torch.Tensor:
        v = v[..., None] / dim_t
        return torch.stack((v[..., 0::2].sin(), v[..., 1::2].cos()), dim=-1).flatten(-2)

    return torch.cat((embed(y), embed(x)), dim=-1).reshape(h * w, -1)


class _AttentionLayer(nn.Module):
    """Post-norm residual attention; `name` is the official attribute of the attention module."""

    def __init__(self, dim: int, heads: int, name: str) -> None:
        super().__init__()
        self._name = name
        setattr(self, name, nn.MultiheadAttention(dim, heads))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x, memory, x_pos, memory_pos, mask=None):
        attn = getattr(self, self._name)
        out = attn(x + x_pos, memory + memory_pos, memory, attn_mask=mask, need_weights=False)[0]
        return self.norm(x + out)


class MaskTransformer(nn.Module):
    def __init__(
        self,
        hidden_dim: int,
        ff_dim: int,
        mask_dim: int,
        num_queries: int,
        num_heads: int,
        dec_layers: int,
        lang_dim: int,
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.self_attn_layers = nn.ModuleList(
            _AttentionLayer(hidden_dim, num_heads, "self_attn") for _ in range(dec_layers)
        )
        self.cross_attn_layers = nn.ModuleList(
            _AttentionLayer(hidden_dim, num_heads, "multihead_attn") for _ in range(dec_layers)
        )
        self.ffn_layers = nn.ModuleList(FFNLayer(hidden_dim, ff_dim) for _ in range(dec_layers))
        self.decoder_norm = nn.LayerNorm(hidden_dim)
        self.query_feat = nn.Embedding(num_queries, hidden_dim)
        self.query_embed = nn.Embedding(num_queries, hidden_dim)
        self.level_embed = nn.Embedding(1, hidden_dim)
        self.lang_embed = nn.Linear(hidden_dim, lang_dim)
        self.cls_logit_scale = nn.Parameter(torch.ones([]))
        self.mask_embed = MaskEmbedMlp(hidden_dim, mask_dim)

    def _class_logits(self, out: torch.Tensor, class_embeddings: torch.Tensor) -> torch.Tensor:
        """normalised queries (B, Q, D) -> sigmoid class logits (B, Q, C)."""
        lang = self.lang_embed(out)
        lang = lang / (lang.norm(dim=-1, keepdim=True) + 1e-7)
        return self.cls_logit_scale.exp() * lang @ class_embeddings.t()[None]

    def heads(
        self, queries: torch.Tensor, mask_features: list[torch.Tensor], class_embeddings: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Prediction heads (official `forward_prediction_heads`).

        queries (Q, B, D); mask_features[v] (B, C_mask, h_v, w_v) per view; class_embeddings
        (C, lang_dim) L2-normalised -> class logits (B, Q, C), mask logits per view (B, Q, h_v, w_v).
        """
        out = self.decoder_norm(queries).transpose(0, 1)
        embed = self.mask_embed(out)
        masks = [torch.einsum("bqc,bchw->bqhw", embed, f) for f in mask_features]
        return self._class_logits(out, class_embeddings), masks

    def attention_heads(
        self, queries: torch.Tensor, grid_features: list[torch.Tensor], class_embeddings: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The heads before a layer: class logits (B, Q, C) and that layer's attention mask
        (B*heads, Q, sum h*w) bool (True = blocked), from the mask features already resized to the
        stride-16 grids (grid_features[v] (B, C_mask, h_v, w_v)).

        Official: mask logits at stride 2, then resized to the grid. Bilinear resizing is linear and
        acts per channel, so resize(embed . f) = embed . resize(f) (up to float rounding), at 1/64
        of the cost; the stride-2 masks of these heads are not outputs."""
        out = self.decoder_norm(queries).transpose(0, 1)
        embed = self.mask_embed(out)
        small = torch.cat([torch.einsum("bqc,bchw->bqhw", embed, f).flatten(2) for f in grid_features], 2)
        blocked = small.sigmoid()[:, None].repeat(1, self.num_heads, 1, 1)
        return self._class_logits(out, class_embeddings), blocked.flatten(0, 1) < 0.5

    def forward(
        self,
        memory: list[torch.Tensor],
        memory_pos: list[torch.Tensor],
        mask_features: list[torch.Tensor],
        class_embeddings: torch.Tensor,
    ) -> dict:
        """memory[v] (B, D, h_v, w_v) stride-16 features; memory_pos[v] (h_v*w_v, D) their position
        embedding; mask_features[v] (B, C_mask, h2_v, w2_v).

        -> {"pred_logits" (B, Q, C), "pred_masks" [v] (B, Q, h2_v, w2_v), "out_queries" (Q, B, D),
            "aux_outputs": [{"pred_logits"}] per earlier head (their stride-2 masks are not
            computed: `attention_heads`)}.
        """
        grids = [tuple(m.shape[-2:]) for m in memory]
        src = torch.cat([m.flatten(2).permute(2, 0, 1) for m in memory]) + self.level_embed.weight[0]
        pos = torch.cat(memory_pos)[:, None]
        B = src.shape[1]
        query_pos = self.query_embed.weight[:, None].repeat(1, B, 1)
        x = self.query_feat.weight[:, None].repeat(1, B, 1)
        small = [
            F.interpolate(f, size=g, mode="bilinear", align_corners=False)
            for f, g in zip(mask_features, grids)
        ]
        logits, attn_mask = self.attention_heads(x, small, class_embeddings)
        aux = []
        layers = list(zip(self.cross_attn_layers, self.self_attn_layers, self.ffn_layers))
        for i, (cross, self_attn, ffn) in enumerate(layers):
            attn_mask[attn_mask.all(-1)] = False
            x = cross(x, src, query_pos, pos, attn_mask)
            x = self_attn(x, x, query_pos, query_pos)
            x = ffn(x)
            aux.append({"pred_logits": logits})
            if i + 1 < len(layers):
                logits, attn_mask = self.attention_heads(x, small, class_embeddings)
        logits, masks = self.heads(x, mask_features, class_embeddings)
        return {"pred_logits": logits, "pred_masks": masks, "out_queries": x, "aux_outputs": aux}
