"""2D rotary position embedding (CroCo / DUSt3R / MUSt3R / Pi3 flavour).

The head dimension is split in two halves: the first half is rotated by the token's y index, the
second by its x index. Each half of size d uses `inv_freq = 1 / base**(arange(0, d, 2) / d)` and
`rotate_half(t) = cat(-t[d/2:], t[:d/2])`. Cos / sin tables are cached per (d, device, dtype)
for positions 0 .. `max_position` - 1 (default 4096 patches per side), so a call costs one gather
and no host sync (no `pos.max().item()`; the table entry for a position does not depend on the
table length, so results are the same as with a table sized to the input). A position at or above
`max_position` raises an IndexError on CPU (a device-side assert on CUDA).
"""

from __future__ import annotations

import torch
from torch import nn


class RoPE2D(nn.Module):
    """Apply 2D RoPE to `(B, heads, T, head_dim)` tensors given `(B, T, 2)` integer positions (y, x).

    base:  frequency base (100 for every anchor model).
    f0:    frequency scale multiplying every inverse frequency (CroCo's F0, e.g. 512/768 for
           `RoPE100_512:768`; 1 unless a checkpoint was trained at another resolution).
    max_position: size of the cached tables (positions must be < max_position).
    """

    def __init__(self, base: float = 100.0, f0: float = 1.0, max_position: int = 4096) -> None:
        super().__init__()
        self.base = float(base)
        self.f0 = float(f0)
        self.max_position = int(max_position)
        self._cache: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._last: tuple | None = None

    def _tables(self, dim: int, length: int, device, dtype) -> tuple[torch.Tensor, torch.Tensor]:
        key = (dim, length, device, dtype)
        tables = self._cache.get(key)
        if tables is None:
            inv_freq = self.f0 / (self.base ** (torch.arange(0, dim, 2, device=device).float() / dim))
            t = torch.arange(length, device=device, dtype=inv_freq.dtype)
            freqs = torch.einsum("i,j->ij", t, inv_freq)
            freqs = torch.cat((freqs, freqs), dim=-1)
            # cos / sin of the float32 angles, then rounded: computing them from angles already
            # rounded to bf16 (as CroCo does) costs up to ~0.03 rad at position 13
            tables = (freqs.cos().to(dtype), freqs.sin().to(dtype))
            self._cache[key] = tables
        return tables

    def full_tables(
        self, pos: torch.Tensor, head_dim: int, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, signed sin (B or 1, 1, T, head_dim) for `pos` (B, T, 2): y tables on the first half
        of the head, x on the second; the sign of `rotate_half` is folded into sin.

        The last result is kept and reused while the same `pos` object comes back (every layer of
        a forward pass gets the same one), so the gathers run once per forward, not once per layer.
        `pos` must not be modified in place between calls. A (B, T, 2) `pos` that is a stride-0
        expansion of one (T, 2) layout gives (1, 1, T, head_dim) tables.
        """
        key = (head_dim, dtype, pos.device, pos.shape)
        last = self._last
        if last is not None and last[0] is pos and last[1] == key:
            return last[2]
        half = head_dim // 2
        cos, sin = self._tables(half, self.max_position, pos.device, dtype)
        quarter = half // 2
        signed_sin = torch.cat((-sin[:, :quarter], sin[:, quarter:]), dim=-1)
        layout = pos[:1] if pos.dim() == 3 and pos.shape[0] > 1 and pos.stride(0) == 0 else pos
        y, x = layout[..., 0], layout[..., 1]
        tables = (
            torch.cat((cos[y], cos[x]), dim=-1)[:, None],
            torch.cat((signed_sin[y], signed_sin[x]), dim=-1)[:, None],
        )
        self._last = (pos, key, tables)
        return tables

    def forward(self, tokens: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """tokens (B, heads, T, head_dim), pos (B, T, 2) int64 -> same shape as tokens."""
        head_dim = tokens.shape[-1]
        if head_dim % 4:
            raise ValueError(f"RoPE2D needs a head dim divisible by 4, got {head_dim}")
        cos, signed_sin = self.full_tables(pos, head_dim, tokens.dtype)
        return torch.addcmul(tokens * cos, swap_quarters(tokens), signed_sin)


def swap_quarters(t: torch.Tensor) -> torch.Tensor:
    """Swap the two quarters inside each half of the last dim: `rotate_half` of the y half and of
    the x half without its sign (the sign lives in the signed sin table). One copy, no cat/neg."""
    return t.unflatten(-1, (2, 2, t.shape[-1] // 4)).flip(-2).flatten(-3)
