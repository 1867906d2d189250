"""2D rotary position embedding (CroCo / DUSt3R / MUSt3R / Pi3 flavour).

The head dimension is split in two halves: the first half is rotated by the token's y index, the
second by its x index. Each half of size d uses `inv_freq = 1 / base**(arange(0, d, 2) / d)` and
`rotate_half(t) = cat(-t[d/2:], t[:d/2])`. Cos / sin tables are cached per (d, max position,
device, dtype), so repeated calls at the same resolution cost one gather.
"""

from __future__ import annotations

import torch
from torch import nn


def _rotate_half(t: torch.Tensor) -> torch.Tensor:
    half = t.shape[-1] // 2
    return torch.cat((-t[..., half:], t[..., :half]), dim=-1)


class RoPE2D(nn.Module):
    """Apply 2D RoPE to `(B, heads, T, head_dim)` tensors given `(B, T, 2)` integer positions (y, x).

    base:  frequency base (100 for every anchor model).
    f0:    frequency scale multiplying every inverse frequency (CroCo's F0, e.g. 512/768 for
           `RoPE100_512:768`; 1 unless a checkpoint was trained at another resolution).
    """

    def __init__(self, base: float = 100.0, f0: float = 1.0) -> None:
        super().__init__()
        self.base = float(base)
        self.f0 = float(f0)
        self._cache: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}

    def _tables(self, dim: int, length: int, device, dtype) -> tuple[torch.Tensor, torch.Tensor]:
        key = (dim, length, device, dtype)
        tables = self._cache.get(key)
        if tables is None:
            inv_freq = self.f0 / (self.base ** (torch.arange(0, dim, 2, device=device).float() / dim))
            t = torch.arange(length, device=device, dtype=inv_freq.dtype)
            freqs = torch.einsum("i,j->ij", t, inv_freq).to(dtype)
            freqs = torch.cat((freqs, freqs), dim=-1)
            tables = (freqs.cos(), freqs.sin())
            self._cache[key] = tables
        return tables

    def _apply_1d(self, t: torch.Tensor, pos: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor):
        # pos (B, T) -> (B, 1, T, d) tables broadcast over heads
        c = cos[pos][:, None]
        s = sin[pos][:, None]
        return t * c + _rotate_half(t) * s

    def forward(self, tokens: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """tokens (B, heads, T, head_dim), pos (B, T, 2) int64 -> same shape as tokens."""
        head_dim = tokens.shape[-1]
        if head_dim % 4:
            raise ValueError(f"RoPE2D needs a head dim divisible by 4, got {head_dim}")
        dim = head_dim // 2
        length = int(pos.max().item()) + 1 if pos.numel() else 1
        cos, sin = self._tables(dim, length, tokens.device, tokens.dtype)
        y, x = tokens.split(dim, dim=-1)
        y = self._apply_1d(y, pos[..., 0], cos, sin)
        x = self._apply_1d(x, pos[..., 1], cos, sin)
        return torch.cat((y, x), dim=-1)
