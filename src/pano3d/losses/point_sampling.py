"""Point sampling of multi-view mask logits / masks (Mask2Former's `point_sample`, over views).

A point is (view index, x, y) with x, y in [0, 1] normalised image coordinates, x to the right.
Values are read by bilinear interpolation inside the point's own view, with the convention of
`F.grid_sample(..., align_corners=False)`: pixel centres sit at (i + 0.5) / size, so the same
normalised point reads the same image location at every resolution (low-res logits and full-res
masks alike). Interpolation never mixes two views.

Unlike Mask2Former (grid_sample's zero padding), the default padding is "border": with zero
padding a point within half a pixel of the image edge reads a value blended with 0, and that band
is wider for the low-res logits than for the full-res GT masks, so even a perfect prediction would
be penalised there.
"""

from __future__ import annotations

from typing import Literal

import torch

# a sampled `valid` value below this means some bilinear neighbour of the point is invalid
FULLY_VALID = 0.999


def sample_uniform_points(
    num_points: int,
    num_views: int,
    batch_shape: tuple[int, ...] = (),
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points uniform over (view, y, x).

    Returns views (*batch_shape, P) int64 and coords (*batch_shape, P, 2) float32 (x, y) in [0, 1).
    """
    shape = (*batch_shape, num_points)
    rand_device = generator.device if generator is not None else device
    views = torch.randint(0, num_views, shape, generator=generator, device=rand_device)
    coords = torch.rand((*shape, 2), generator=generator, device=rand_device)
    return views.to(device), coords.to(device)


def point_sample_views(
    values: torch.Tensor,
    views: torch.Tensor,
    coords: torch.Tensor,
    padding: Literal["zeros", "border"] = "border",
) -> torch.Tensor:
    """Bilinearly sample multi-view maps at points.

    values: (R, N, h, w) maps (R masks / channels over N views).
    views:  (P,) points shared by all rows, or (C, P) one point set per row (C = R, or R = 1 to read
            one map with C point sets); int64 view indices.
    coords: (P, 2) or (C, P, 2) (x, y) in [0, 1].
    padding: "border" clamps to the nearest edge pixel; "zeros" reads 0 outside the image
             (grid_sample's default, which Mask2Former uses).
    Returns (R, P) or (C, P) in the dtype of `values`, float32 for bool / integer maps (which are
    read without converting the whole map); differentiable w.r.t. `values`.
    """
    num_rows, _, height, width = values.shape
    dtype = values.dtype if values.is_floating_point() else torch.float32
    flat = values.reshape(num_rows, -1)
    x = coords[..., 0].to(dtype) * width - 0.5
    y = coords[..., 1].to(dtype) * height - 0.5
    if padding == "border":
        x = x.clamp(0, width - 1)
        y = y.clamp(0, height - 1)
    x0, y0 = x.floor(), y.floor()
    # per axis: (integer index clamped into the image, bilinear weight, 0 when outside the image)
    axes = []
    for start, frac_of, size in ((x0, x, width), (y0, y, height)):
        frac = frac_of - start
        start = start.long()
        terms = []
        for offset, weight in ((0, 1 - frac), (1, frac)):
            index = start + offset
            inside = (index >= 0) & (index <= size - 1)
            terms.append((index.clamp(0, size - 1), weight * inside))
        axes.append(terms)
    view_base = views * (height * width)
    result = 0
    for xi, wx in axes[0]:
        for yi, wy in axes[1]:
            index = view_base + yi * width + xi
            if index.dim() == 1:
                picked = flat[:, index]
            elif num_rows == 1:
                picked = flat[0][index]
            else:
                picked = torch.gather(flat, 1, index)
            result = result + picked.to(dtype) * (wx * wy)
    return result


def sample_uncertain_points(
    mask_logits: torch.Tensor,
    valid: torch.Tensor,
    num_points: int,
    oversample_ratio: float,
    importance_sample_ratio: float,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mask2Former's uncertainty-based point sampling, over all views of each mask.

    Draws `oversample_ratio * num_points` uniform candidates per mask, keeps the
    `importance_sample_ratio * num_points` most uncertain ones (uncertainty = -|logit|; candidates
    touching invalid pixels are never chosen) and adds uniform random points for the rest.

    mask_logits: (M, N, h, w) (not differentiated through).
    valid:       (N, H, W) bool.
    Returns views (M, P) int64 and coords (M, P, 2).
    """
    num_masks, num_views = mask_logits.shape[:2]
    device = mask_logits.device
    num_candidates = max(int(num_points * oversample_ratio), num_points)
    num_uncertain = int(importance_sample_ratio * num_points)
    views, coords = sample_uniform_points(num_candidates, num_views, (num_masks,), generator, device)
    with torch.no_grad():
        uncertainty = -point_sample_views(mask_logits.detach().float(), views, coords).abs()
        candidate_valid = valid_point_weights(valid, views, coords)
        uncertainty = uncertainty.masked_fill(candidate_valid == 0, float("-inf"))
        top = uncertainty.topk(num_uncertain, dim=1).indices
    views = torch.gather(views, 1, top)
    coords = torch.gather(coords, 1, top[..., None].expand(-1, -1, 2))
    random_views, random_coords = sample_uniform_points(
        num_points - num_uncertain, num_views, (num_masks,), generator, device
    )
    return torch.cat([views, random_views], dim=1), torch.cat([coords, random_coords], dim=1)


def valid_point_weights(valid: torch.Tensor, views: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """1.0 for points whose bilinear neighbours are all valid pixels, else 0.0.

    valid: (N, H, W) bool; views (P,) or (M, P); coords (P, 2) or (M, P, 2).
    Returns (1, P) or (M, P) float32.
    """
    sampled = point_sample_views(valid[None], views, coords, padding="border")
    return (sampled >= FULLY_VALID).float()
