"""Which integer each class is written as in label files (instance PNGs, panoptic.json).

A prediction made with a ScanNet class set writes that benchmark's ids, as ScanNet's own files do:
`scannet20` and `nyu40` their NYU40 ids (desk 14, refrigerator 24, ...), `scannet200` its ScanNet
category ids. Every other class list (the model's own, ScanNet++ lists whose benchmark ids start at
0, a user file) writes class index + 1, so that 0 stays free for "none".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pano3d.classes import load_class_set

BENCHMARK_SETS = ("scannet20", "nyu40", "scannet200")


@dataclass(frozen=True)
class CategoryIds:
    """ids[c]: the written id of class index c; convention: the class set they come from, or
    "index+1"."""

    ids: np.ndarray
    convention: str


def category_ids(class_names: list[str]) -> CategoryIds:
    """The ids of `class_names`: a benchmark's when the list is exactly one of `BENCHMARK_SETS`."""
    for name in BENCHMARK_SETS:
        class_set = load_class_set(name)
        if list(class_set.names) == list(class_names):
            return CategoryIds(np.asarray(class_set.ids, np.int64), name)
    return CategoryIds(np.arange(1, len(class_names) + 1, dtype=np.int64), "index+1")
