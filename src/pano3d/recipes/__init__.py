"""Steps of the shipped recipes that need the whole system: they predict with a model and score
the result with `pano3d.eval`'s own code, so they sit above `eval` in the layers.

- `confidence_fit`: phase D of recipe v2 (`training/fit_confidence.py`), the confidence rows refit
  to the errors of the exported points;
- `real_photos`: a model scored on real photos with ground truth (`training/real_photos.py`).
"""
