"""Label lookups from the ids stored in dataset label images to class indices (-1 = ignore).

ScanNet `label-filt/` PNGs hold raw ScanNet category ids (the `id` column of
`scannetv2-labels.combined.tsv`, shipped with the dataset); some exports store NYU40 ids instead.
- ScanNet20 classes are NYU40 ids: raw -> NYU40 needs the combined TSV; NYU40 -> index is direct.
- ScanNet200 classes are raw ids: raw -> index is direct (NYU40 labels cannot give ScanNet200).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Literal

import numpy as np

from pano3d.classes import ClassSet
from pano3d.errors import UserError

MAX_LABEL_ID = 65535  # 16-bit label images


def lookup_from_ids(class_ids: tuple[int, ...], size: int = MAX_LABEL_ID + 1) -> np.ndarray:
    """(size,) int64 array: stored id -> index of that id in `class_ids`, else -1."""
    lookup = np.full(size, -1, dtype=np.int64)
    for index, class_id in enumerate(class_ids):
        lookup[class_id] = index
    return lookup


def read_raw_to_nyu40(tsv: Path) -> dict[int, int]:
    """`scannetv2-labels.combined.tsv`: raw category `id` -> `nyu40id`."""
    if not Path(tsv).is_file():
        raise UserError(f"label map {tsv} not found; point 'label_map_tsv' at scannetv2-labels.combined.tsv")
    with open(tsv, encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle, delimiter="\t")
        if not reader.fieldnames or not {"id", "nyu40id"} <= set(reader.fieldnames):
            raise UserError(f"{tsv}: needs tab-separated columns 'id' and 'nyu40id' (ScanNet's combined TSV)")
        mapping = {}
        for line, row in enumerate(reader, start=2):
            try:
                mapping[int(row["id"])] = int(row["nyu40id"] or 0)
            except ValueError:
                raise UserError(f"{tsv}:{line}: 'id' and 'nyu40id' must be integers") from None
    return mapping


def scannet_lookup(
    class_set: ClassSet, label_source: Literal["raw", "nyu40"], label_map_tsv: Path | None
) -> np.ndarray:
    """Lookup for ScanNet label images holding `label_source` ids into `class_set` indices."""
    if class_set.name == "scannet200":
        if label_source != "raw":
            raise UserError("ScanNet200 needs raw ScanNet category ids in label-filt/ (label_source: raw)")
        return lookup_from_ids(class_set.ids)
    nyu40_lookup = lookup_from_ids(class_set.ids)
    if label_source == "nyu40":
        return nyu40_lookup
    if label_map_tsv is None:
        raise UserError(
            "config key 'label_map_tsv': raw ScanNet ids need scannetv2-labels.combined.tsv to map to "
            f"{class_set.name}; give its path, or set label_source: nyu40 if the PNGs hold NYU40 ids"
        )
    lookup = np.full(MAX_LABEL_ID + 1, -1, dtype=np.int64)
    for raw_id, nyu40_id in read_raw_to_nyu40(label_map_tsv).items():
        if 0 <= raw_id <= MAX_LABEL_ID and 0 <= nyu40_id <= MAX_LABEL_ID:
            lookup[raw_id] = nyu40_lookup[nyu40_id]
    return lookup
