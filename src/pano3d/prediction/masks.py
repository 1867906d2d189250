"""Mask logits at mask resolution -> probabilities at frame resolution, tile by tile (torch).

mask_logits (K, N, h, w) are bilinearly resized to the frame size H x W (PyTorch's
`align_corners=False` rule), then passed through a sigmoid. Nothing of size (K, N, H, W) is
built: work goes one frame and one band of rows at a time, with at most `tile_elements` floats
per tile. Used by the panoptic post-processing and by `Prediction.relevance`.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
import torch.nn.functional as F


def _bilinear_taps(out_size: int, in_size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Source indices i0, i1 and weight of i1 for each output index (align_corners=False)."""
    scale = in_size / out_size
    src = ((torch.arange(out_size, dtype=torch.float64) + 0.5) * scale - 0.5).clamp(min=0.0)
    i0 = src.floor().long().clamp(max=in_size - 1)
    i1 = (i0 + 1).clamp(max=in_size - 1)
    return i0, i1, (src - i0).float()


def resize_logits_rows(logits: torch.Tensor, size: tuple[int, int], rows: slice) -> torch.Tensor:
    """Bilinear resize of (K, h, w) logits to (K, H, W), computing only output rows `rows`.

    Equals `F.interpolate(logits[None], size, mode="bilinear", align_corners=False)[0][:, rows]`:
    rows are interpolated by hand (two source rows per output row), columns by `F.interpolate`.
    """
    height, width = size
    y0, y1, wy = (t[rows].to(logits.device) for t in _bilinear_taps(height, logits.shape[1]))
    logits = logits.float()
    vertical = torch.lerp(logits.index_select(1, y0), logits.index_select(1, y1), wy[None, :, None])
    num, band, _ = vertical.shape
    flat = vertical.reshape(num * band, 1, -1)
    return F.interpolate(flat, size=width, mode="linear", align_corners=False).reshape(num, band, width)


def iter_mask_probability_tiles(
    mask_logits: torch.Tensor, size: tuple[int, int], tile_elements: int = 1 << 23, channels: int = 0
) -> Iterator[tuple[int, slice, torch.Tensor]]:
    """Yield (frame, rows, probabilities (K, len(rows), W)) covering every frame of (K, N, h, w).

    Bands hold about `tile_elements` values per channel row, counting max(K, `channels`) channels
    (pass the number of classes when the caller expands tiles to (C, rows, W)).
    """
    num_queries, num_frames = mask_logits.shape[:2]
    height, width = size
    band = max(1, min(height, tile_elements // max(1, max(num_queries, channels) * width)))
    for frame in range(num_frames):
        frame_logits = mask_logits[:, frame].float()
        for start in range(0, height, band):
            rows = slice(start, min(height, start + band))
            yield frame, rows, resize_logits_rows(frame_logits, size, rows).sigmoid_()
