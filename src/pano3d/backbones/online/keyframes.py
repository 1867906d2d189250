"""Keyframes of the online backbone: `count` frame indices spread by linspace over a sequence.

One function for the three users: whole-sequence prediction and streaming round the linspace
positions (`rounding="round"`, duplicates merged), the official MUSt3R offline sequence truncates
them like `np.linspace(..., dtype=int)` (`rounding="floor"`, parity with the official code).
First and last frame are always included; `count` is clamped to [1, num_frames].
"""

from __future__ import annotations

from typing import Literal

import numpy as np


def linspace_keyframes(
    num_frames: int, count: int, rounding: Literal["round", "floor"] = "round"
) -> list[int]:
    """Sorted keyframe indices in [0, num_frames - 1] (module doc)."""
    count = max(1, min(count, num_frames))
    if rounding == "floor":
        return np.linspace(0, num_frames - 1, count, dtype=int).tolist()
    if rounding != "round":
        raise ValueError(f"rounding must be 'round' or 'floor', got {rounding!r}")
    return sorted({int(i) for i in np.linspace(0, num_frames - 1, count).round()})
