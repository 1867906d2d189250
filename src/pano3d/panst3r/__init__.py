"""PanSt3R (naver/panst3r) beside the Pano3D head: same MUSt3R backbone, DINOv2 branch, input mixer,
pixel-shuffle / LoftUp upscaler, mask transformer with sigmoid classes against text embeddings,
and the official post-processing. See docs/panst3r.md.

    model = load_panst3r("folder/")          # from `pano3d convert panst3r CKPT.pth ... folder/`
    out = model.predict(images, num_keyframes=4)
"""

from pano3d.panst3r.config import PanSt3RConfig, panst3r_preset
from pano3d.panst3r.io import load_panst3r
from pano3d.panst3r.model import PanSt3R
from pano3d.panst3r.postprocess import panoptic_postprocess

__all__ = ["PanSt3R", "PanSt3RConfig", "load_panst3r", "panoptic_postprocess", "panst3r_preset"]
