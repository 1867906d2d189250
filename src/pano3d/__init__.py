"""Pano3D: unified feed-forward 3D reconstruction and 3D panoptic segmentation."""

__version__ = "0.1.0"

__all__ = ["__version__"]
