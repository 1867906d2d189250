"""Embeddings cached per (encoder, prompt template, class list) on disk.

Cache folder: `$PANO3D_CACHE_DIR/text` or `~/.cache/pano3d/text`. Files are plain `.npy` written
atomically; a corrupt or mismatched file is ignored and recomputed.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np

from pano3d.text.encoders import get_text_encoder
from pano3d.utils.atomic import atomic_write_bytes

DEFAULT_TEMPLATE = "{}"


def cache_dir() -> Path:
    root = os.environ.get("PANO3D_CACHE_DIR") or Path.home() / ".cache" / "pano3d"
    return Path(root) / "text"


def format_prompts(names: list[str], template: str = DEFAULT_TEMPLATE) -> list[str]:
    if "{}" not in template:
        raise ValueError(f"prompt template {template!r} must contain '{{}}'")
    return [template.replace("{}", name) for name in names]


def embed_texts(
    names: list[str], encoder_spec: str = "minilm", template: str = DEFAULT_TEMPLATE, use_cache: bool = True
) -> np.ndarray:
    """names -> (T, D) float32 L2-normalised embeddings of `template.format(name)`."""
    prompts = format_prompts(list(names), template)
    key = hashlib.sha256(json.dumps([encoder_spec, prompts]).encode("utf-8")).hexdigest()[:32]
    path = cache_dir() / f"{key}.npy"
    if use_cache and path.is_file():
        try:
            cached = np.load(path, allow_pickle=False)
            if cached.shape[0] == len(prompts):
                return cached.astype(np.float32)
        except (OSError, ValueError):
            pass
    embeddings = get_text_encoder(encoder_spec).encode(prompts).astype(np.float32)
    if use_cache:
        buffer = io.BytesIO()
        np.save(buffer, embeddings, allow_pickle=False)
        try:
            atomic_write_bytes(path, buffer.getvalue())
        except Exception:  # a read-only home must not break inference
            pass
    return embeddings
