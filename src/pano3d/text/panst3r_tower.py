"""Class-name embeddings of PanSt3R's text towers, from a local Hugging Face folder (never a hub).

Official `TextEncoder` (naver/panst3r `model/text_encoder.py`): prompt template, tokenizer with
the padding of the model, `pooler_output` of the text model with the tokenizer's attention mask,
then L2 normalisation. Needs the optional `transformers` + `sentencepiece` packages
(`pip install pano3d[panst3r]`); predicting with stored embeddings does not.

    siglip   "This is a photo of {}."   padding to the tokenizer's max length   768-d
    siglip2  "this is a photo of {}"    padding to 64                           768-d
    clip     "a photo of {}"            padding to the longest prompt           512-d
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from pano3d.errors import UserError

TEMPLATES = {
    "siglip": ("This is a photo of {}.", {"padding": "max_length"}),
    "siglip2": ("this is a photo of {}", {"padding": "max_length", "max_length": 64}),
    "clip": ("a photo of {}", {"padding": True}),
}
EMBED_DIMS = {"siglip": 768, "siglip2": 768, "clip": 512}


def load_text_tower(folder: str | Path, kind: str):
    """-> (tokenizer, model) read from `folder` only (local_files_only), model in eval mode."""
    folder = Path(folder)
    if not (folder / "config.json").is_file():
        raise UserError(f"text encoder folder {folder} has no config.json (a Hugging Face model folder)")
    try:
        import transformers
    except ImportError:
        raise UserError(
            "class names need the optional packages transformers and sentencepiece: "
            "pip install 'pano3d[panst3r]'"
        ) from None
    classes = {
        "siglip": ("AutoTokenizer", "SiglipTextModel"),
        "siglip2": ("AutoTokenizer", "Siglip2TextModel"),
        "clip": ("CLIPTokenizer", "CLIPTextModel"),
    }
    if kind not in classes:
        raise UserError(f"unknown text encoder {kind!r}; allowed: {', '.join(classes)}")
    tok_name, model_name = classes[kind]
    try:
        tokenizer = getattr(transformers, tok_name).from_pretrained(str(folder), local_files_only=True)
        model = getattr(transformers, model_name).from_pretrained(str(folder), local_files_only=True)
    except (OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"cannot load the {kind} text encoder from {folder}: {first}") from None
    return tokenizer, model.eval()


class PanSt3RTextEncoder:
    """pano3d text-encoder protocol (`pano3d.text.encoders`) over a PanSt3R text tower.

    Spec `panst3r:KIND:FOLDER`; `encode` takes finished prompts (the template already applied)."""

    def __init__(self, kind: str, folder: str | Path) -> None:
        self.kind = kind
        self.spec = f"panst3r:{kind}:{folder}"
        self.dim = EMBED_DIMS.get(kind, 0)
        self._tokenizer, self._model = load_text_tower(folder, kind)

    @torch.no_grad()
    def encode(self, prompts: Sequence[str], batch_size: int = 32):
        """prompts -> (T, D) float32 numpy, L2-normalised (official `TextEncoder.forward`)."""
        tokenizer_args = TEMPLATES[self.kind][1]
        out = []
        for i in range(0, len(prompts), batch_size):
            inputs = self._tokenizer(list(prompts[i : i + batch_size]), return_tensors="pt", **tokenizer_args)
            out.append(self._model(**inputs).pooler_output.float())
        emb = torch.cat(out) if out else torch.zeros(0, self.dim)
        return (emb / emb.norm(dim=-1, keepdim=True)).numpy()


def embed_class_names(folder: str | Path, names: Sequence[str], kind: str) -> torch.Tensor:
    """names -> (C, D) float32 L2-normalised embeddings of the kind's prompt template."""
    template = TEMPLATES[kind][0]
    return torch.from_numpy(PanSt3RTextEncoder(kind, folder).encode([template.format(n) for n in names]))
