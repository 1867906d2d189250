"""Converters from official checkpoints to pano3d model folders (`pano3d convert`).

`must3r.convert_must3r(src, out)` for MUSt3R `.pth` files; `pi3.convert_pi3(src, out)` for Pi3.
Untrusted pickles are read with `safe_load.load_checkpoint` (no code execution).
"""
