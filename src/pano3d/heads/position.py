"""2D sine positional encoding of a patch grid, as in DETR / Mask2Former (`normalize=True`).

Channels are `[y-features | x-features]`, each half interleaving sin and cos:
`pe[..., 2j] = sin(c / T^(2j/d))`, `pe[..., 2j+1] = cos(c / T^(2j/d))` with `c` the 1-based row
(or column) index normalised to `(0, 2*pi]` and `d = dim / 2`.
"""

from __future__ import annotations

import math

import torch


def sine_position_encoding(
    height: int,
    width: int,
    dim: int,
    temperature: float = 10000.0,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Positional encoding of an `height x width` grid -> (height * width, dim), row-major."""
    if dim % 4:
        raise ValueError(f"sine position encoding needs dim divisible by 4, got {dim}")
    half = dim // 2
    eps, scale = 1e-6, 2 * math.pi
    y = torch.arange(1, height + 1, device=device, dtype=torch.float64)
    x = torch.arange(1, width + 1, device=device, dtype=torch.float64)
    y = y / (y[-1] + eps) * scale
    x = x / (x[-1] + eps) * scale
    freq_index = torch.arange(half, device=device, dtype=torch.float64)
    denominators = temperature ** (2 * torch.div(freq_index, 2, rounding_mode="floor") / half)

    def encode(coords: torch.Tensor) -> torch.Tensor:  # (L,) -> (L, half)
        angles = coords[:, None] / denominators
        return torch.stack((angles[:, 0::2].sin(), angles[:, 1::2].cos()), dim=-1).flatten(1)

    pe_y = encode(y)[:, None, :].expand(height, width, half)
    pe_x = encode(x)[None, :, :].expand(height, width, half)
    return torch.cat((pe_y, pe_x), dim=-1).reshape(height * width, dim).to(dtype)
