"""Two-phase (memory update / render) supervision of the online model (paper Sec. 3.4, App. A).

Per training sequence of N views, k update views are sampled; the update phase fills the memory
from them and the render phase predicts all N views. Both phases' predictions are concatenated
along the view axis, update views first:

    concatenated view axis = [update views (k, in ascending order)] + [render views (all N)]

and so are the GT (`concat_update_render`). One Hungarian matching of the concatenated masks
against the scene-level targets then forces each query to cover the same instance in both phases.
This is equivalent to the paper's Fig. A1 (both phases tiled over all N views, frames not selected
for the update masked in the update phase): the masked copies simply are not materialised.

Render views that do not overlap any update view are masked (`view_valid` False): the fraction of
their valid pixels whose 3D point projects inside an update view with a consistent depth must
reach `min_overlap`. The update views always overlap themselves. One set of update views is
shared by the whole batch (the paper trains with one sequence per device).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import torch

from pano3d.backbones.base import GeometryOutput
from pano3d.errors import UserError
from pano3d.geometry.transforms import depth_to_local_points, se3_inverse
from pano3d.losses.config import TwoPhaseConfig
from pano3d.losses.targets import Targets, build_batch_targets, restrict_targets

LayerPrediction = tuple[torch.Tensor, torch.Tensor]


def sample_update_views(
    num_views: int, num_update: int, generator: torch.Generator | None = None, include_first: bool = True
) -> torch.Tensor:
    """k = min(num_update, num_views) distinct view indices in ascending order, (k,) int64.

    With `include_first`, view 0 (the reference frame of the global pointmaps) is always chosen.
    """
    if num_views < 1 or num_update < 1:
        raise UserError(
            f"two-phase training needs >= 1 view and >= 1 update view, got {num_views}, {num_update}"
        )
    num_update = min(num_update, num_views)
    if include_first:
        rest = torch.randperm(num_views - 1, generator=generator)[: num_update - 1] + 1
        chosen = torch.cat([torch.zeros(1, dtype=torch.int64), rest])
    else:
        chosen = torch.randperm(num_views, generator=generator)[:num_update]
    return chosen.sort().values


def concat_update_render(values: torch.Tensor, update_views: torch.Tensor) -> torch.Tensor:
    """GT laid out like the concatenated predictions: (B, N, ...) -> (B, k + N, ...)."""
    return torch.cat([values[:, update_views.to(values.device)], values], dim=1)


def view_overlap(
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    camera_poses: torch.Tensor,
    update_views: torch.Tensor,
    depth_rtol: float = 0.1,
    stride: int = 4,
) -> torch.Tensor:
    """Fraction of each view's valid pixels that some update view also sees, from GT geometry.

    A pixel is seen by an update view when its 3D point lies in front of that camera, projects
    inside its image onto a pixel with valid depth z_obs, and |z_projected - z_obs| <= rtol * z_obs
    (so points hidden behind other surfaces do not count).
    depth (N, H, W), intrinsics (N, 3, 3), camera_poses (N, 4, 4) c2w. Returns (N,) in [0, 1]
    (update views get 1; views without valid depth get 0).
    """
    height, width = depth.shape[-2:]
    local = depth_to_local_points(depth[None].float(), intrinsics[None].float())[0]  # (N, H, W, 3)
    local, sampled_depth = local[:, ::stride, ::stride], depth[:, ::stride, ::stride]
    poses = camera_poses.float()
    world = local @ poses[:, None, :3, :3].transpose(-1, -2) + poses[:, None, None, :3, 3]  # (N, h, w, 3)
    valid = sampled_depth > 0
    seen = torch.zeros_like(valid)
    for u in update_views.tolist():
        world_to_camera = se3_inverse(poses[u])
        in_camera = world @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
        z = in_camera[..., 2]
        pixels = in_camera @ intrinsics[u].float().T
        col = (pixels[..., 0] / z.clamp(min=1e-8)).round()
        row = (pixels[..., 1] / z.clamp(min=1e-8)).round()
        inside = (z > 0) & (col >= 0) & (col <= width - 1) & (row >= 0) & (row <= height - 1)
        observed = depth[u][row.clamp(0, height - 1).long(), col.clamp(0, width - 1).long()]
        consistent = (observed > 0) & ((z - observed).abs() <= depth_rtol * observed)
        seen |= inside & consistent
    overlap = (seen & valid).flatten(1).sum(1).float() / valid.flatten(1).sum(1).clamp(min=1).float()
    overlap[update_views.to(overlap.device)] = 1.0
    return overlap


@dataclass
class TwoPhasePlan:
    """update_views: (k,) int64 ascending. view_valid: (B, k + N) bool over the concatenated view axis.
    overlap: (B, N) overlap of every render view with the update views."""

    update_views: torch.Tensor
    view_valid: torch.Tensor
    overlap: torch.Tensor


def plan_two_phase(
    batch: dict, config: TwoPhaseConfig | None = None, generator: torch.Generator | None = None
) -> TwoPhasePlan:
    """Sample the update views and mask the render views without overlap, for a collated batch
    with `depth` (B, N, H, W), `intrinsics` (B, N, 3, 3) and `camera_poses` (B, N, 4, 4)."""
    config = config or TwoPhaseConfig()
    depth = batch["depth"]
    num_views = depth.shape[1]
    update_views = sample_update_views(
        num_views, config.num_update_views, generator, config.include_first_view
    )
    overlap = torch.stack(
        [
            view_overlap(
                depth[b],
                batch["intrinsics"][b],
                batch["camera_poses"][b],
                update_views,
                config.overlap_depth_rtol,
                config.overlap_pixel_stride,
            )
            for b in range(depth.shape[0])
        ]
    )
    render_valid = overlap >= config.min_overlap
    update_valid = torch.ones(depth.shape[0], update_views.numel(), dtype=torch.bool, device=depth.device)
    return TwoPhasePlan(update_views, torch.cat([update_valid, render_valid], dim=1), overlap)


def concat_targets(targets: Targets, update_views: torch.Tensor, view_valid: torch.Tensor) -> Targets:
    """Scene-level targets over the concatenated view axis: masks (M, k + N, H, W).

    view_valid: (k + N,) bool. Targets left without a valid pixel are dropped.
    """
    index = update_views.to(targets.masks.device)
    masks = torch.cat([targets.masks[:, index], targets.masks], dim=1)
    valid = torch.cat([targets.valid[index], targets.valid], dim=0)
    concatenated = Targets(targets.labels, masks, valid)
    return restrict_targets(concatenated, view_valid.to(valid.device)[:, None, None].expand_as(valid))


def two_phase_targets(batch: dict, plan: TwoPhasePlan) -> list[Targets]:
    """Concatenated-view targets of every sequence of a collated batch (see `build_batch_targets`)."""
    return [
        concat_targets(t, plan.update_views, plan.view_valid[b])
        for b, t in enumerate(build_batch_targets(batch))
    ]


def two_phase_geometry_batch(batch: dict, plan: TwoPhasePlan) -> dict:
    """`depth`, `intrinsics`, `camera_poses` over the concatenated view axis, for the geometry losses
    (pass `view_valid=plan.view_valid`; the reference view stays at index 0 with `include_first_view`)."""
    return {
        key: concat_update_render(batch[key], plan.update_views)
        for key in ("depth", "intrinsics", "camera_poses")
    }


def combine_phase_predictions(
    update_layers: Sequence[LayerPrediction], render_layers: Sequence[LayerPrediction]
) -> list[LayerPrediction]:
    """Per decoder layer: class logits stacked as phases (B, 2, K, C+1) (matching and the class loss
    average over them) and mask logits concatenated along views (B, K, k + N, h, w)."""
    if len(update_layers) != len(render_layers):
        raise ValueError(
            f"{len(update_layers)} update-phase layers vs {len(render_layers)} render-phase layers"
        )
    return [
        (torch.stack([update_cls, render_cls], dim=1), torch.cat([update_masks, render_masks], dim=2))
        for (update_cls, update_masks), (render_cls, render_masks) in zip(update_layers, render_layers)
    ]


def combine_phase_geometry(update: GeometryOutput, render: GeometryOutput) -> GeometryOutput:
    """Both phases' geometry concatenated along the view axis (update views first); `raw` is dropped
    and a field missing (None) in either phase stays None."""
    combined = {}
    for field in fields(GeometryOutput):
        a, b = getattr(update, field.name), getattr(render, field.name)
        combined[field.name] = (
            None if a is None or b is None or field.name == "raw" else torch.cat([a, b], dim=1)
        )
    return replace(render, **combined)
