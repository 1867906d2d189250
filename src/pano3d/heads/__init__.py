"""The Pano3D segmentation head: feature bridge, upscaler, mask decoder and class heads."""

from pano3d.heads.bridge import FeatureBridge, PixelShuffleUpscaler, pixel_shuffle_channels_last
from pano3d.heads.class_head import DenseClassHead, TextClassHead
from pano3d.heads.config import HeadConfig
from pano3d.heads.grad_scale import scale_gradient
from pano3d.heads.mask_decoder import MaskDecoder, SegmentationOutput, attention_block_mask
from pano3d.heads.position import sine_position_encoding
from pano3d.heads.segmentation_head import Pano3DHead

__all__ = [
    "DenseClassHead",
    "FeatureBridge",
    "HeadConfig",
    "MaskDecoder",
    "Pano3DHead",
    "PixelShuffleUpscaler",
    "SegmentationOutput",
    "TextClassHead",
    "attention_block_mask",
    "pixel_shuffle_channels_last",
    "scale_gradient",
    "sine_position_encoding",
]
