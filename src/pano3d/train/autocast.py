"""Moved: training's precision is decided in `pano3d.runtime.precision` (by measurement)."""

from __future__ import annotations

from pano3d.runtime.precision import Precision, probe_bf16, resolve_precision

__all__ = ["Precision", "probe_bf16", "resolve_precision"]
