"""Pano3D: unified feed-forward 3D reconstruction and 3D panoptic segmentation.

The two convenience entry points are loaded on first use (`import pano3d` stays light, and every
`import pano3d.<module>` runs this file):

- `pano3d.predict(model, images, options=None, **kwargs) -> Prediction`
  (`pano3d.inference.predictor.predict`);
- `pano3d.save(prediction, out_dir, options=None) -> Path`: every output of docs/outputs.md,
  atomically (`pano3d.export.writer.write_outputs`).
"""

__version__ = "0.1.0"

__all__ = ["__version__", "predict", "save"]


def __getattr__(name: str):
    # function-level imports for start-up time: the root package must not pull torch and the
    # exporters into every `import pano3d.<module>` (allow-listed in tests/test_import_graph.py)
    if name == "predict":
        from pano3d.inference.predictor import predict

        return predict
    if name == "save":  # lazy for start-up time, like predict
        from pano3d.export.writer import write_outputs

        return write_outputs
    raise AttributeError(f"module 'pano3d' has no attribute {name!r}")
