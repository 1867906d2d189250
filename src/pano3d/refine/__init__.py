"""`--refine`: bundle-adjusted cameras from real image correspondences, and the dense panoptic
cloud re-fused on them (docs/refine.md). `refine_prediction(prediction, RefineOptions()) ->
(Prediction, RefineReport)`; pycolmap does the adjustment and the mapping, XFeat + LighterGlue
(`pano3d[refine]`) or COLMAP's SIFT the matching."""

from pano3d.refine.config import RefineOptions
from pano3d.refine.refine import check_refinable, refine_prediction
from pano3d.refine.report import RefineReport

__all__ = ["RefineOptions", "RefineReport", "check_refinable", "refine_prediction"]
