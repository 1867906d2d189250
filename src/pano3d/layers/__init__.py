"""Reusable transformer blocks shared by the backbones and the mask decoder."""

from pano3d.layers.attention import SelfAttention
from pano3d.layers.layer_scale import LayerScale
from pano3d.layers.mlp import Mlp
from pano3d.layers.onednn_linear import OneDNNLinear, use_onednn_linears
from pano3d.layers.rope2d import RoPE2D

__all__ = ["LayerScale", "Mlp", "OneDNNLinear", "RoPE2D", "SelfAttention", "use_onednn_linears"]
