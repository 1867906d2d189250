"""Typed configs of every training loss (weights, sampling sizes, thresholds).

All defaults are the values of the Pano3D paper (Sec. 4.1) or of the official anchors it builds on
(Mask2Former, MUSt3R, Pi3); `docs/losses.md` says where each number comes from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pano3d.errors import UserError
from pano3d.losses.dense_aux import DenseAuxLossConfig


@dataclass
class SetCriterionConfig:
    """Mask2Former set-prediction loss (class CE + mask BCE + mask dice), also used as matching costs.

    Defaults follow the Pano3D paper (Sec. 4.1): lambda_cls 2, lambda_dice 2, lambda_bce 5. Note that
    Mask2Former's own config uses dice 5 (`MODEL.MASK_FORMER.DICE_WEIGHT: 5.0`); set
    `dice_weight=5` to reproduce it. The matcher uses the same three weights as costs (as Mask2Former).
    """

    class_weight: float = 2.0
    bce_weight: float = 5.0
    dice_weight: float = 2.0
    eos_coef: float = 0.1  # class-CE weight of the no-object class
    num_points: int = 12544  # points per mask for the loss (Mask2Former: 112 * 112)
    oversample_ratio: float = 3.0
    importance_sample_ratio: float = 0.75
    match_num_points: int = 12544  # points shared by all masks for the matching cost
    deep_supervision: bool = True  # supervise every decoder layer, not only the final one

    def validate(self) -> None:
        for name in ("class_weight", "bce_weight", "dice_weight", "eos_coef"):
            if getattr(self, name) < 0:
                raise UserError(f"config key 'set_criterion.{name}': must be >= 0, got {getattr(self, name)}")
        if self.num_points < 1 or self.match_num_points < 1:
            raise UserError("config keys 'set_criterion.num_points' / 'match_num_points': must be >= 1")
        if self.oversample_ratio < 1:
            raise UserError(
                f"config key 'set_criterion.oversample_ratio': must be >= 1, got {self.oversample_ratio}"
            )
        if not 0.0 <= self.importance_sample_ratio <= 1.0:
            raise UserError(
                "config key 'set_criterion.importance_sample_ratio': must be in [0, 1], "
                f"got {self.importance_sample_ratio}"
            )


@dataclass
class OnlineGeometryConfig:
    """MUSt3R loss: ConfLoss(Regr3D(L21, norm_mode='?avg_dis', loss_in_log), alpha=0.2)."""

    alpha: float = 0.2  # weight of the -log(conf) regulariser
    metric_scale: bool = False  # divide the prediction by the GT factor (learn metric scale)
    loss_in_log: bool = True  # compare xyz/|xyz| * log1p(|xyz|) instead of xyz
    # "absolute": alpha as given (MUSt3R). "median": alpha x the term's median error over the
    # batch's valid pixels (no gradient). The optimal confidence is max(1, alpha_eff / error), so
    # with "absolute" a model whose errors are all far above alpha learns C = 1 everywhere (the
    # small default model did: docs/results.md); "median" with alpha 1 keeps C > 1 on the better
    # half of the points, ranked by their error.
    alpha_mode: str = "absolute"
    # views that share less than this with the reference view (GT depth reprojection, the
    # `two_phase.view_overlap` test) leave the global term (their local term stays): their pose
    # cannot be read from the images (issue 27: 60-90 deg pairs of the procedural scans share a
    # median 9 %, pairs beyond 90 deg nothing). 0 keeps every view (MUSt3R; the v2 recipe).
    min_reference_overlap: float = 0.0

    def validate(self) -> None:
        if self.alpha < 0:
            raise UserError(f"config key 'online.alpha': must be >= 0, got {self.alpha}")
        if not 0.0 <= self.min_reference_overlap <= 1.0:
            raise UserError(
                "config key 'online.min_reference_overlap': must be in [0, 1], "
                f"got {self.min_reference_overlap}"
            )
        if self.alpha_mode not in ("absolute", "median"):
            raise UserError(
                f"config key 'online.alpha_mode': 'absolute' or 'median', got {self.alpha_mode!r}"
            )


@dataclass
class AllToAllGeometryConfig:
    """Pi3 losses: L_pts + normal_weight * L_normal + camera_weight * L_cam + conf_weight * L_conf."""

    align_num_points: int = 4096  # valid points used to solve the optimal scale s*
    depth_weight_floor: float = 0.1  # w = 1 / max(z, floor * mean z)
    normal_weight: float = 1.0  # 0 disables (Pi3 uses it only on high / middle quality datasets)
    edge_rtol: float = 0.03  # GT depth edges excluded from the normal loss
    camera_weight: float = 0.1
    translation_weight: float = 100.0  # L_cam = translation_weight * L_t + L_R
    huber_delta: float = 0.1
    conf_weight: float = 0.05  # 0 disables the confidence BCE
    conf_error_threshold: float = 0.02  # BCE target is 1 where the per-pixel point error is below this

    def validate(self) -> None:
        if self.align_num_points < 1:
            raise UserError(
                f"config key 'all_to_all.align_num_points': must be >= 1, got {self.align_num_points}"
            )
        for name in ("depth_weight_floor", "normal_weight", "edge_rtol", "camera_weight", "conf_weight"):
            if getattr(self, name) < 0:
                raise UserError(f"config key 'all_to_all.{name}': must be >= 0, got {getattr(self, name)}")
        if self.huber_delta <= 0:
            raise UserError(f"config key 'all_to_all.huber_delta': must be > 0, got {self.huber_delta}")


@dataclass
class TwoPhaseConfig:
    """Two-phase (memory update / render) supervision of the online model (paper Appendix A)."""

    num_update_views: int = 5  # k frames sampled for the update phase (the paper does not give k)
    include_first_view: bool = True  # the reference frame (view 0) is always in the memory
    min_overlap: float = 0.05  # render views seeing less of the update views than this are masked
    overlap_depth_rtol: float = 0.1  # |z_projected - z_observed| <= rtol * z_observed counts as visible
    overlap_pixel_stride: int = 4  # overlap is measured on every stride-th pixel in x and y

    def validate(self) -> None:
        if self.num_update_views < 1:
            raise UserError(
                f"config key 'two_phase.num_update_views': must be >= 1, got {self.num_update_views}"
            )
        if not 0.0 <= self.min_overlap <= 1.0:
            raise UserError(f"config key 'two_phase.min_overlap': must be in [0, 1], got {self.min_overlap}")
        if self.overlap_depth_rtol <= 0 or self.overlap_pixel_stride < 1:
            raise UserError("config keys 'two_phase.overlap_depth_rtol' > 0 and 'overlap_pixel_stride' >= 1")


@dataclass
class LossConfig:
    """All loss settings. L_total = lambda_geo * L_geo + L_sem (see `pano3d.losses.total`)."""

    set_criterion: SetCriterionConfig = field(default_factory=SetCriterionConfig)
    online: OnlineGeometryConfig = field(default_factory=OnlineGeometryConfig)
    all_to_all: AllToAllGeometryConfig = field(default_factory=AllToAllGeometryConfig)
    two_phase: TwoPhaseConfig = field(default_factory=TwoPhaseConfig)
    # the paper's Sec. 4.1 weighs geometry x10 relative to segmentation (its Eq. 3 writes the
    # balancing factor on L_sem; we put it on L_geo, which is what Sec. 4.1 and Tab. 5 describe)
    lambda_geo: float = 10.0
    # dense auxiliary losses on the mask features (not in the paper; need HeadConfig.dense_aux)
    dense_aux: DenseAuxLossConfig = field(default_factory=DenseAuxLossConfig)

    def validate(self) -> None:
        self.dense_aux.validate()
        if self.lambda_geo < 0:
            raise UserError(f"config key 'lambda_geo': must be >= 0, got {self.lambda_geo}")
        self.set_criterion.validate()
        self.online.validate()
        self.all_to_all.validate()
        self.two_phase.validate()
