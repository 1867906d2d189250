"""MUSt3R memory decoder: blocks that self-attend within a view and cross-attend to the memory.

Block (official `CachedDecoderBlock`): x += SA(norm1 x) with 2D RoPE; x += CA(norm2 x, memory)
with keys / values `projk / projv(norm_y(memory))`, no RoPE; x += MLP(norm3 x).

One call processes `groups` of views, each group sharing one image size (the official
multi-aspect-ratio path); a plain call is one group. Semantics (official `MUSt3R.forward`):

* projection `feat_embed_enc_to_dec`; `image2_embed` is added to every view except, when the
  memory is initialised (`memory is None`), the first view of the first group (the reference).
* update (`render=False`): the memory of layer l for this pass is `memory_l + new tokens_l` (the
  layer inputs of all new views); each view attends to all of it except its own new tokens, unless
  it is the only view and the memory is empty. After the pass the feedback MLP adds
  `fc2(GELU(fc1(feedback_norm(new_{L-1}))))` to the new tokens of layers 0..L-2, and the
  result is stored (`kv`: `cat(projk, projv)(norm_y t)`, `norm_y`: `norm_y t`, `raw`: `t`).
  The new views get image ids `num_images + arange(n)` in group order.
* render (`render=True`): every view attends to the whole memory, which is left unchanged.

Cross-attention queries of all views are concatenated into one sequence per batch element (with
a boolean mask for the "not its own tokens" rule) instead of repeating the memory per view;
mathematically identical, and the memory is never copied per view. Inside frame streams
(`pano3d.runtime.streams`) the views of a call are split over threads (`view_streams.py`).
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.backbones.image_tokens import DESCRIPTOR_DIM
from pano3d.backbones.online.decoder_io import DecoderGroup, DecoderOutput, concat_views, split_views
from pano3d.backbones.online.memory import Memory, MemoryAppend
from pano3d.backbones.online.pointmap_head import LinearPointmapHead
from pano3d.backbones.online.view_streams import ViewChunks, merge_renders, select_views
from pano3d.layers.attention import SelfAttention
from pano3d.layers.mlp import Mlp
from pano3d.layers.precision import float_stream
from pano3d.layers.rope2d import RoPE2D
from pano3d.runtime.streams import run_streams, split_evenly, stream_count

NORM_EPS = 1e-6
FEEDBACK_NORM_EPS = 1e-5  # the official feedback_norm is a plain nn.LayerNorm


class MemoryCrossAttention(nn.Module):
    """query (B, Nq, D), key / value (B, Nk, D) already projected -> (B, Nq, D).

    attn_mask: (Nq, Nk) bool, True = may attend, or None.
    """

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)

    def prepare_kv(self, memory_tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.projk(memory_tokens), self.projv(memory_tokens)

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        attn_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        B, Nq, D = query.shape
        h = self.num_heads

        def heads(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(B, t.shape[1], h, D // h).transpose(1, 2)

        q = heads(self.projq(query))
        k, v = heads(key), heads(value)
        if k.dtype != q.dtype:
            k, v = k.to(q.dtype), v.to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.proj(out.transpose(1, 2).reshape(B, Nq, D))


class MemoryDecoderBlock(nn.Module):
    """Self-attention (per view, RoPE), cross-attention to memory (all views at once), MLP."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, rope: RoPE2D, memory_mode: str) -> None:
        super().__init__()
        self.memory_mode = memory_mode
        self.norm1 = nn.LayerNorm(dim, eps=NORM_EPS)
        self.attn = SelfAttention(dim, num_heads, qkv_bias=True, rope=rope)
        self.norm2 = nn.LayerNorm(dim, eps=NORM_EPS)
        self.norm_y = nn.LayerNorm(dim, eps=NORM_EPS)
        self.cross_attn = MemoryCrossAttention(dim, num_heads)
        self.norm3 = nn.LayerNorm(dim, eps=NORM_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def prepare_memory(self, tokens: torch.Tensor) -> torch.Tensor:
        """Layer-input tokens (B, T, D) -> stored form (B, T, D_mem) for this block's memory mode."""
        if self.memory_mode == "raw":
            return tokens
        normed = self.norm_y(tokens).to(tokens.dtype)
        if self.memory_mode == "norm_y":
            return normed
        return torch.cat(self.cross_attn.prepare_kv(normed), dim=-1)

    def memory_keys_values(self, stored: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Stored memory (B, Nm, D_mem) -> projected keys, values (B, Nm, D)."""
        if self.memory_mode == "kv":
            return stored.chunk(2, dim=-1)
        normed = self.norm_y(stored) if self.memory_mode == "raw" else stored
        return self.cross_attn.prepare_kv(normed)

    def forward(
        self,
        views: list[torch.Tensor],
        pos: list[torch.Tensor],
        stored_memory: torch.Tensor,
        attn_mask: torch.Tensor | None,
        batch_size: int,
    ) -> list[torch.Tensor]:
        """views[g] (B*n_g, N_g, D), pos[g] (B*n_g, N_g, 2) -> updated views."""
        views = [x + self.attn(self.norm1(x), p) for x, p in zip(views, pos)]
        query = concat_views([self.norm2(x) for x in views], batch_size)
        key, value = self.memory_keys_values(stored_memory)
        cross = self.cross_attn(query, key, value, attn_mask)
        views = [x + c for x, c in zip(views, split_views(cross, views, batch_size))]
        return [x + self.mlp(self.norm3(x)) for x in views]


def _view_of_each_token(groups: list[DecoderGroup], device) -> torch.Tensor:
    """(sum n_g N_g,) index (in call order) of the view each new token belongs to."""
    offsets = itertools.accumulate([0] + [g.tokens.shape[1] for g in groups][:-1])
    return torch.cat(
        [
            torch.arange(off, off + g.tokens.shape[1], device=device).repeat_interleave(g.tokens.shape[2])
            for off, g in zip(offsets, groups)
        ]
    )


def _not_own_tokens_mask(view_of_token: torch.Tensor, num_memory_tokens: int) -> torch.Tensor:
    """(Nq, Nm + Nq) bool: every query may attend the old memory and the other views' new tokens."""
    old = torch.ones(len(view_of_token), num_memory_tokens, dtype=torch.bool, device=view_of_token.device)
    return torch.cat((old, view_of_token[:, None] != view_of_token[None, :]), dim=1)


class MemoryDecoder(nn.Module):
    """State-dict keys equal the official MUSt3R decoder's (`blocks_dec.*`, `feedback_layer.*`, ...)."""

    def __init__(
        self,
        enc_dim: int,
        dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float,
        patch_size: int,
        rope: RoPE2D,
        feedback: str = "single_mlp",
        memory_mode: str = "kv",
        correspondence_bias: float = 0.0,
    ) -> None:
        super().__init__()
        self.embed_dim = dim
        self.memory_mode = memory_mode
        # optional (not official): per layer and head, beta * cos(descriptors) added to the memory
        # cross-attention logits; the descriptors are stored as one more memory "layer"
        self.correspondence_bias = (
            nn.Parameter(torch.full((depth, num_heads), float(correspondence_bias)))
            if correspondence_bias
            else None
        )
        self.feat_embed_enc_to_dec = nn.Linear(enc_dim, dim)
        self.image2_embed = nn.Parameter(0.02 * torch.randn(1, 1, dim))
        self.blocks_dec = nn.ModuleList(
            MemoryDecoderBlock(dim, num_heads, mlp_ratio, rope, memory_mode) for _ in range(depth)
        )
        if feedback == "single_mlp":
            self.feedback_layer: nn.Module | None = Mlp(dim, 4 * dim)
            last = self.feedback_layer.fc2
        elif feedback == "single_linear":
            self.feedback_layer = last = nn.Linear(dim, dim)
        else:
            self.feedback_layer = last = None
        if last is not None:  # zero-initialised: the feedback starts inactive (as official)
            with torch.no_grad():
                last.weight.zero_()
                last.bias.zero_()
        self.feedback_norm = (
            nn.LayerNorm(dim, eps=FEEDBACK_NORM_EPS) if self.feedback_layer is not None else None
        )
        self.norm_dec = nn.LayerNorm(dim, eps=NORM_EPS)
        self.head_dec = LinearPointmapHead(dim, patch_size)

    @property
    def depth(self) -> int:
        return len(self.blocks_dec)

    @property
    def memory_dim(self) -> int:
        return 2 * self.embed_dim if self.memory_mode == "kv" else self.embed_dim

    def set_memory_mode(self, mode: str) -> None:
        """Switch how memory is cached (outputs are unchanged; existing Memory objects become invalid)."""
        if mode not in ("kv", "norm_y", "raw"):
            raise ValueError(f"unknown memory mode {mode!r}; allowed: kv, norm_y, raw")
        self.memory_mode = mode
        for block in self.blocks_dec:
            block.memory_mode = mode

    def empty_memory(self, batch_size: int, device=None, dtype: torch.dtype = torch.float32) -> Memory:
        if self.correspondence_bias is None:
            return Memory.empty(self.depth, batch_size, self.memory_dim, device=device, dtype=dtype)
        dims = [self.memory_dim] * self.depth + [DESCRIPTOR_DIM]
        return Memory.empty(
            len(dims), batch_size, self.memory_dim, device=device, dtype=dtype, layer_dims=dims
        )

    def _query_descriptors(self, groups: list[DecoderGroup], batch_size: int) -> torch.Tensor:
        """(B, sum n_g N_g, D_desc) descriptors of the call's views, in concat_views order."""
        if any(g.descriptors is None for g in groups):
            raise ValueError("a decoder with a correspondence bias needs the encoder's descriptors")
        return torch.cat([g.descriptors.reshape(batch_size, -1, g.descriptors.shape[-1]) for g in groups], 1)

    def _bias_masks(
        self, query: torch.Tensor, stored: torch.Tensor, attn_mask: torch.Tensor | None
    ) -> list[torch.Tensor]:
        """Per layer, the float attention mask (B, heads, Nq, Nm): beta_l,h * cos, -inf where blocked."""
        cos = (query.float() @ stored.float().transpose(1, 2))[:, None]  # (B, 1, Nq, Nm)
        masks = [beta[None, :, None, None] * cos for beta in self.correspondence_bias]
        if attn_mask is None:
            return masks
        return [m.masked_fill(~attn_mask, float("-inf")) for m in masks]

    def _project(self, groups: list[DecoderGroup], initialising: bool) -> list[torch.Tensor]:
        """Encoder tokens -> decoder views (B*n_g, N_g, D) with image2_embed added."""
        views = []
        for g, group in enumerate(groups):
            B, n, N, _ = group.tokens.shape
            x = self.feat_embed_enc_to_dec(group.tokens)
            x = float_stream(x)  # float32 residual stream under autocast (pano3d.layers.precision)
            embed = self.image2_embed.to(x.dtype)
            if initialising and g == 0:
                x = torch.cat((x[:, :1], x[:, 1:] + embed), dim=1)
            else:
                x = x + embed
            views.append(x.reshape(B * n, N, -1))
        return views

    def _feedback(self, new_tokens: list[torch.Tensor]) -> list[torch.Tensor]:
        if self.feedback_layer is None:
            return new_tokens
        offset = self.feedback_layer(self.feedback_norm(new_tokens[-1]))
        return [t + offset for t in new_tokens[:-1]] + [new_tokens[-1]]

    def _in_place_allowed(self, groups: list[DecoderGroup]) -> bool:
        if not torch.is_grad_enabled():
            return True
        return not (
            any(g.tokens.requires_grad for g in groups) or any(p.requires_grad for p in self.parameters())
        )

    def forward(
        self,
        groups: list[DecoderGroup],
        memory: Memory | None = None,
        render: bool = False,
        return_all_features: bool = False,
        replay: bool = False,
    ) -> DecoderOutput:
        """Run one decoder call. `replay=True` is an update that returns the new tokens without storing
        them (offline refinement). See the module docstring for the semantics."""
        if render and memory is None:
            raise ValueError("render needs a memory; call update first")
        if render and replay:
            raise ValueError("render and replay are exclusive")
        num_views = sum(g.tokens.shape[1] for g in groups)
        streams = stream_count(num_views, groups[0].tokens.device) if render else 1
        if streams > 1:  # rendered views never see each other: whole decoder passes side by side
            parts = [select_views(groups, s) for s in split_evenly(num_views, streams)]
            outputs = run_streams(
                lambda part: self([grp for _, grp in part], memory, True, return_all_features), parts
            )
            return merge_renders(outputs, parts, len(groups), memory)
        B = groups[0].tokens.shape[0]
        initialising = memory is None
        views = self._project(groups, initialising)
        pos = [g.pos.reshape(-1, *g.pos.shape[2:]) for g in groups]
        sizes = [g.tokens.shape[1] * g.tokens.shape[2] for g in groups]
        if memory is None:
            memory = self.empty_memory(B, device=views[0].device, dtype=views[0].dtype)
        keep_all = [[g.tokens] for g in groups] if return_all_features else None

        update = not render
        attn_mask = None
        view_of_token = None
        if update:
            view_of_token = _view_of_each_token(groups, views[0].device)
            if memory.num_tokens > 0 or num_views > 1:
                attn_mask = _not_own_tokens_mask(view_of_token, memory.num_tokens)
            staging = MemoryAppend(memory, sum(sizes), in_place=self._in_place_allowed(groups))
            new_layer_inputs = []

        layer_masks = None
        if self.correspondence_bias is not None:
            new_descriptors = self._query_descriptors(groups, B)
            stored_descriptors = (
                staging.keys(self.depth, new_descriptors) if update else memory.layer(self.depth)
            )
            layer_masks = self._bias_masks(new_descriptors, stored_descriptors, attn_mask)

        def mask_of(index: int) -> torch.Tensor | None:
            return attn_mask if layer_masks is None else layer_masks[index].to(views[0].dtype)

        chunks = None
        if update and keep_all is None:
            streams = stream_count(num_views, views[0].device)
            if streams > 1:  # the views stay split until the last layer
                chunks = ViewChunks(groups, split_evenly(num_views, streams))
                view_chunks, pos_chunks = chunks.split(views, B), chunks.split(pos, B)
        for index, block in enumerate(self.blocks_dec):
            if chunks is not None:  # per layer: memory rows of every view, then each view's update
                view_chunks, layer_input = chunks.update_layer(
                    block, view_chunks, pos_chunks, mask_of(index), B, staging, index
                )
                new_layer_inputs.append(layer_input)
                continue
            if update:
                layer_input = concat_views(views, B)
                new_layer_inputs.append(layer_input)
                stored = staging.keys(index, block.prepare_memory(layer_input))
            else:
                stored = memory.layer(index)
            views = block(views, pos, stored, mask_of(index), B)
            if keep_all is not None:
                for g, x in enumerate(views):
                    keep_all[g].append(x.reshape(B, groups[g].tokens.shape[1], *x.shape[1:]))

        if chunks is not None:
            views = chunks.merge(view_chunks, B)
        new_tokens = None
        out_memory = memory
        if update:
            final = self._feedback(new_layer_inputs)
            new_tokens = [block.prepare_memory(t) for block, t in zip(self.blocks_dec, final)]
            if self.correspondence_bias is not None:
                new_tokens.append(new_descriptors)  # the last memory "layer"
            if not replay:
                labels = (view_of_token + memory.num_images).expand(B, -1)
                out_memory = staging.commit(new_tokens, labels, num_views)

        raw, features = [], []
        for g, (group, x) in enumerate(zip(groups, views)):
            n, N = group.tokens.shape[1:3]
            final_tokens = self.norm_dec(x)
            raw.append(self.head_dec(final_tokens, group.image_size).reshape(B, n, *group.image_size, -1))
            final_tokens = final_tokens.reshape(B, n, N, -1)
            if keep_all is not None:
                keep_all[g][-1] = final_tokens
                features.append(keep_all[g])
            else:
                features.append([group.tokens, final_tokens])
        return DecoderOutput(out_memory, raw, features, new_tokens, view_of_token if update else None)
