"""2D RoPE with the per-token rotation tables computed once per forward, not once per layer.

`RoPE2D.forward(tokens, pos)` gathers cos / sin for every token and reads `pos.max()` (a device
sync) on every call. When all sequences of a batch share one position layout, as in ViT-style
models, `RoPE2DPositions` holds that layout once and caches its gathered tables per
(head dim, dtype); `PositionsRoPE2D` accepts such an object wherever a position tensor goes,
so the existing `SelfAttention(rope=...)` works unchanged and the result equals `RoPE2D`:

    rope = PositionsRoPE2D(base=100)
    positions = RoPE2DPositions(pos, max_position=max(h, w))     # pos (T, 2) int64 (y, x)
    q = rope(q, positions)                                        # q (B, heads, T, head_dim)

A `pos` tensor still takes the `RoPE2D` path.
"""

from __future__ import annotations

import torch

from pano3d.layers.rope2d import RoPE2D, swap_quarters


class RoPE2DPositions:
    """A (T, 2) int64 (y, x) layout, repeated `repeats` times along the sequence, shared by every
    sequence of a batch; `max_position` >= every entry of pos."""

    def __init__(
        self,
        pos: torch.Tensor,
        max_position: int,
        repeats: int = 1,
        _tables: dict[tuple, tuple[torch.Tensor, torch.Tensor]] | None = None,
    ) -> None:
        if pos.ndim != 2 or pos.shape[-1] != 2:
            raise ValueError(f"positions must be (T, 2), got {tuple(pos.shape)}")
        self.pos = pos
        self.max_position = int(max_position)
        self.repeats = int(repeats)
        self._tables = {} if _tables is None else _tables

    def __len__(self) -> int:
        return self.repeats * self.pos.shape[0]

    def tiled(self, times: int) -> RoPE2DPositions:
        """The layout of `times` such sequences concatenated (the rotation tables are shared)."""
        return RoPE2DPositions(self.pos, self.max_position, self.repeats * times, self._tables)

    def tables(self, rope: RoPE2D, head_dim: int, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin (T, head_dim) of one repeat: y tables on the first half of the head, x on the second."""
        key = (rope.base, rope.f0, head_dim, dtype)
        cached = self._tables.get(key)
        if cached is None:
            half = head_dim // 2
            cos, sin = rope._tables(half, self.max_position + 1, self.pos.device, dtype)
            y, x = self.pos[:, 0], self.pos[:, 1]
            cached = (torch.cat((cos[y], cos[x]), dim=-1), torch.cat((sin[y], sin[x]), dim=-1))
            self._tables[key] = cached
        return cached

    def signed_tables(
        self, rope: RoPE2D, head_dim: int, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """cos and sin with the sign of `rotate_half` folded in (see `RoPE2D.full_tables`)."""
        key = ("signed", rope.base, rope.f0, head_dim, dtype)
        cached = self._tables.get(key)
        if cached is None:
            cos, sin = self.tables(rope, head_dim, dtype)
            quarters = sin.unflatten(-1, (2, 2, head_dim // 4))
            signed = torch.cat((-quarters[..., :1, :], quarters[..., 1:, :]), dim=-2).flatten(-3)
            cached = (cos, signed)
            self._tables[key] = cached
        return cached


class PositionsRoPE2D(RoPE2D):
    """`RoPE2D` that also takes a `RoPE2DPositions` as `pos` (tables reused across calls)."""

    def forward(self, tokens: torch.Tensor, pos: torch.Tensor | RoPE2DPositions) -> torch.Tensor:
        """tokens (B, heads, T, head_dim), pos (B, T, 2) int64 or RoPE2DPositions of length T."""
        if not isinstance(pos, RoPE2DPositions):
            return super().forward(tokens, pos)
        head_dim = tokens.shape[-1]
        if head_dim % 4:
            raise ValueError(f"RoPE2D needs a head dim divisible by 4, got {head_dim}")
        if tokens.shape[-2] != len(pos):
            raise ValueError(f"{tokens.shape[-2]} tokens but {len(pos)} positions")
        cos, signed_sin = pos.signed_tables(self, head_dim, tokens.dtype)
        # (..., repeats, T, head_dim) so that one copy of the tables serves every repeat
        grouped = tokens.unflatten(-2, (pos.repeats, pos.pos.shape[0]))
        return torch.addcmul(grouped * cos, swap_quarters(grouped), signed_sin).flatten(-3, -2)
