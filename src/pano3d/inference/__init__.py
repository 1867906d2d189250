"""Inference: input frames, the online loop, the predictor, post-processing and streaming.

It produces the `pano3d.prediction.Prediction` record (`pano3d.inference.prediction` re-exports it,
the old import path). Kept free of heavy imports; use the modules directly.
"""
