"""Training losses: Mask2Former set prediction over sequences, MUSt3R / Pi3 geometry, two-phase batching.

    targets = build_batch_targets(batch)                      # list[Targets], one per sequence
    sem = SetCriterion(num_classes, cfg.set_criterion)(layer_predictions, targets)
    geo = online_geometry_loss_from_batch(geometry, batch, cfg.online)   # or all_to_all_...
    loss = total_loss(geo["loss_geo"], sem.total, cfg.lambda_geo)

See docs/losses.md for the formulas, defaults and the choices made where the references are silent.
"""

from pano3d.losses.config import (
    AllToAllGeometryConfig,
    LossConfig,
    OnlineGeometryConfig,
    SetCriterionConfig,
    TwoPhaseConfig,
)
from pano3d.losses.dense_aux import DenseAuxLossConfig, dense_aux_losses
from pano3d.losses.geometry_all_to_all import all_to_all_geometry_loss, all_to_all_geometry_loss_from_batch
from pano3d.losses.geometry_online import online_geometry_loss, online_geometry_loss_from_batch
from pano3d.losses.matcher import HungarianMatcher
from pano3d.losses.set_criterion import SetCriterion, SetCriterionOutput
from pano3d.losses.targets import Targets, build_batch_targets, build_targets
from pano3d.losses.total import total_loss
from pano3d.losses.two_phase import (
    TwoPhasePlan,
    combine_phase_geometry,
    combine_phase_predictions,
    plan_two_phase,
    two_phase_geometry_batch,
    two_phase_targets,
)

__all__ = [
    "AllToAllGeometryConfig",
    "DenseAuxLossConfig",
    "dense_aux_losses",
    "HungarianMatcher",
    "LossConfig",
    "OnlineGeometryConfig",
    "SetCriterion",
    "SetCriterionConfig",
    "SetCriterionOutput",
    "Targets",
    "TwoPhaseConfig",
    "TwoPhasePlan",
    "all_to_all_geometry_loss",
    "all_to_all_geometry_loss_from_batch",
    "build_batch_targets",
    "build_targets",
    "combine_phase_geometry",
    "combine_phase_predictions",
    "online_geometry_loss",
    "online_geometry_loss_from_batch",
    "plan_two_phase",
    "total_loss",
    "two_phase_geometry_batch",
    "two_phase_targets",
]
