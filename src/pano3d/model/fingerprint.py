"""A model folder's fingerprint, recorded in evaluation reports so that a number can be traced to
the exact weights and config that gave it:

    model_folder_hash("pano3d-synth-small")  # -> "sha256:3f1c..." (a shipped name or a folder)

The hash is `pano3d.utils.provenance.folder_hash` (names, sizes and bytes of every file).
"""

from __future__ import annotations

from pathlib import Path

from pano3d.model.io import resolve_model_path
from pano3d.utils.provenance import folder_hash


def model_folder_hash(name_or_path: str | Path) -> str:
    """`folder_hash` of a model given by folder or shipped name (`resolve_model_path`)."""
    return folder_hash(resolve_model_path(name_or_path))
