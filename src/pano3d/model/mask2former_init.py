"""Initialise the mask decoder from a Mask2Former detectron2 checkpoint (`model_final_*.pkl`).

The file is a pickle `{"model": {name: numpy array}, "__author__": ...}`. It is read with a
restricted unpickler that only rebuilds numpy arrays, dtypes and builtin containers; any other
global (a function, a class, `os.system`, ...) is refused before it can run.

Keys are those of `sem_seg_head.predictor.` in the COCO R50 panoptic model: our `MaskDecoder`
uses the same sub-module names, so the mapping strips the prefix. Mask2Former has three feature
levels; we attend to one (the patch grid) and take its 1/16 level embedding (row 1). The class
head is not loaded (our classes come from text embeddings, or a dense head of another size).
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
import torch

from pano3d.errors import UserError
from pano3d.heads.mask_decoder import MaskDecoder

PREDICTOR_PREFIX = "sem_seg_head.predictor."
LEVEL_OF_PATCH_GRID = 1  # Mask2Former levels are strides [32, 16, 8]; patch tokens are stride 14-16

_ALLOWED_GLOBALS = {
    ("collections", "OrderedDict"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),  # protocol-5 pickles of arrays
    ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),  # how protocol-2 pickles store bytes
}


class _RefusedGlobal(pickle.UnpicklingError):
    pass


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED_GLOBALS:
            raise _RefusedGlobal(f"refusing to load global {module}.{name}")
        return super().find_class(module, name)


def load_detectron2_pickle(path: str | Path) -> dict[str, np.ndarray]:
    """Read the `model` mapping of a detectron2 `.pkl` -> {name: ndarray}, refusing code in the file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"Mask2Former checkpoint not found: {path}")
    try:
        data = _RestrictedUnpickler(io.BytesIO(path.read_bytes()), encoding="latin1").load()
    except _RefusedGlobal as exc:
        raise UserError(
            f"{path} is not a plain detectron2 weights pickle ({exc}); only numpy arrays and "
            "builtin containers are accepted"
        ) from None
    except Exception as exc:  # truncated / corrupt pickles raise EOFError, ValueError, ...
        raise UserError(f"cannot read {path} as a detectron2 pickle: {type(exc).__name__}: {exc}") from None
    model = data.get("model") if isinstance(data, dict) else None
    if not isinstance(model, dict):
        raise UserError(f"{path}: expected a mapping with a 'model' entry of weights (detectron2 layout)")
    return {str(k): v for k, v in model.items() if isinstance(v, np.ndarray)}


def init_mask_decoder_from_mask2former(
    decoder: MaskDecoder, pkl_path: str | Path, include_queries: bool = True
) -> list[str]:
    """Copy Mask2Former decoder weights into `decoder`; returns the decoder keys that were set.

    Every transformer layer of `decoder` must exist in the checkpoint (ours may have fewer);
    include_queries=False skips `query_feat` / `query_embed` (e.g. for 200 queries vs COCO's 100).
    Raises `UserError` for a missing key or a shape mismatch.
    """
    weights = load_detectron2_pickle(pkl_path)
    own = decoder.state_dict()
    skip_prefixes = ("class_head.", "frame_embed.")
    if not include_queries:
        skip_prefixes += ("query_feat.", "query_embed.")
    new_state: dict[str, torch.Tensor] = {}
    missing: list[str] = []
    wrong: list[str] = []
    for key, current in own.items():
        if key.startswith(skip_prefixes):
            continue
        source = weights.get(PREDICTOR_PREFIX + key)
        if source is None:
            missing.append(PREDICTOR_PREFIX + key)
            continue
        if key == "level_embed.weight" and source.ndim == 2 and source.shape[0] > LEVEL_OF_PATCH_GRID:
            source = source[LEVEL_OF_PATCH_GRID : LEVEL_OF_PATCH_GRID + 1]
        if tuple(source.shape) != tuple(current.shape):
            wrong.append(f"{key}: checkpoint {tuple(source.shape)} vs model {tuple(current.shape)}")
            continue
        new_state[key] = torch.from_numpy(np.ascontiguousarray(source)).to(current.dtype)
    if missing:
        shown = ", ".join(missing[:8]) + (f", ... ({len(missing) - 8} more)" if len(missing) > 8 else "")
        raise UserError(f"{pkl_path}: Mask2Former checkpoint lacks keys the decoder needs: {shown}")
    if wrong:
        hint = (
            " (use include_queries=False for another number of queries)"
            if any("query" in w for w in wrong)
            else ""
        )
        raise UserError(f"{pkl_path}: shapes do not match: {'; '.join(wrong[:8])}{hint}")
    decoder.load_state_dict(new_state, strict=False)
    return sorted(new_state)
