"""Reusable transformer blocks shared by the backbones and the mask decoder."""

from pano3d.layers.attention import SelfAttention
from pano3d.layers.layer_scale import LayerScale
from pano3d.layers.mlp import Mlp
from pano3d.layers.rope2d import RoPE2D

__all__ = ["LayerScale", "Mlp", "RoPE2D", "SelfAttention"]
