"""Deterministic colours for labels and confidence, shared by the GLB, overlay and viewer exports."""

from __future__ import annotations

import colorsys

import numpy as np

GOLDEN_RATIO_CONJUGATE = 0.618033988749895
NONE_COLOR = (96, 96, 96)
# (position, RGB) stops of matplotlib's viridis, enough for a smooth ramp
_VIRIDIS = np.array(
    [
        [0.00, 68, 1, 84],
        [0.25, 59, 82, 139],
        [0.50, 33, 145, 140],
        [0.75, 94, 201, 98],
        [1.00, 253, 231, 37],
    ],
    np.float64,
)


def label_palette(count: int) -> np.ndarray:
    """(count, 3) uint8 distinct colours; entry i is the same whatever `count` is."""
    colors = np.empty((count, 3), np.uint8)
    for i in range(count):
        hue = (i * GOLDEN_RATIO_CONJUGATE) % 1.0
        saturation = 0.85 - 0.25 * ((i // 3) % 2)
        value = 0.95 - 0.2 * ((i // 2) % 2)
        colors[i] = np.round(np.array(colorsys.hsv_to_rgb(hue, saturation, value)) * 255)
    return colors


def colors_for_labels(labels: np.ndarray, none_value: int) -> np.ndarray:
    """labels (...) int -> (..., 3) uint8; `none_value` gets NONE_COLOR, label l gets palette[l]."""
    labels = np.asarray(labels)
    top = int(labels.max(initial=0))
    palette = np.concatenate([label_palette(max(top, 0) + 1), np.array([NONE_COLOR], np.uint8)])
    index = np.where(labels == none_value, len(palette) - 1, np.clip(labels, 0, None))
    return palette[index]


def semantic_colors(semantic: np.ndarray) -> np.ndarray:
    """(...) class index (-1 none) -> (..., 3) uint8."""
    return colors_for_labels(semantic, none_value=-1)


def instance_colors(instance: np.ndarray) -> np.ndarray:
    """(...) segment id (0 none) -> (..., 3) uint8 (segment id s uses palette entry s)."""
    return colors_for_labels(instance, none_value=0)


def viridis(t: np.ndarray) -> np.ndarray:
    """(...) values in [0, 1] -> (..., 3) uint8 viridis colours."""
    t = np.clip(np.asarray(t, np.float64), 0.0, 1.0)
    channels = [np.interp(t, _VIRIDIS[:, 0], _VIRIDIS[:, c]) for c in (1, 2, 3)]
    return np.round(np.stack(channels, axis=-1)).astype(np.uint8)


def confidence_colors(confidence: np.ndarray) -> np.ndarray:
    """(...) confidence -> (..., 3) uint8 viridis of log(confidence) scaled to its 2-98 % range."""
    conf = np.log(np.maximum(np.asarray(confidence, np.float64), 1e-6))
    if conf.size == 0:
        return np.zeros((*conf.shape, 3), np.uint8)
    lo, hi = np.percentile(conf, [2, 98])
    return viridis((conf - lo) / max(hi - lo, 1e-9))
