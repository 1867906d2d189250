"""Inference: input frames, one runner per model kind, the chunk post-processor, the predictor and
streaming (docs/architecture.md, "Data flow of predict and predict --stream").

It produces the `pano3d.prediction.Prediction` record. Kept free of heavy imports; use the modules
directly.
"""
