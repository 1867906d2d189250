"""Inference: input frames, post-processing of model outputs, and the `Prediction` object.

Kept free of heavy imports; use `pano3d.inference.prediction` / `.postprocess` directly.
"""
