"""Shared helpers of the PanSt3R tests: the official-code fixtures in tests/fixtures/panst3r/."""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file

FIXTURE = Path(__file__).parents[1] / "fixtures" / "panst3r"
SCENES = ("land6", "mixed6")
CLASSES = ["wall", "floor", "ceiling", "table", "chair", "door", "window", "bed", "sofa", "cabinet"]
# view of the k-th official call of forward_dino / _upscaler_wrapper / inference_decoder_render
CALL_VIEWS = {"land6": [0, 1, 3, 5, 2, 4], "mixed6": [0, 1, 5, 3, 2, 4]}


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b|."""
    assert a.shape == b.shape, (tuple(a.shape), tuple(b.shape))
    a, b = a.detach().double(), b.detach().double()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


@functools.cache
def scene(name: str) -> dict[str, dict[str, torch.Tensor]]:
    return {part: load_file(str(FIXTURE / f"{name}_{part}.safetensors"))
            for part in ("inputs", "outputs", "trace", "postprocess")}  # fmt: skip


def scene_images(name: str) -> list[torch.Tensor]:
    inputs = scene(name)["inputs"]
    return [inputs[f"img/{i}"] for i in range(len(inputs["true_shape"]))]


def dinov2_config_folder(root: Path) -> Path:
    """A folder holding only the tiny DINOv2's Hugging Face config.json."""
    folder = root / "dinov2"
    folder.mkdir(exist_ok=True)
    shutil.copy(FIXTURE / "dinov2_config.json", folder / "config.json")
    return folder


def siglip_folder(root: Path) -> Path:
    """A local Hugging Face folder of the tiny SigLIP text tower and its tokenizer."""
    from transformers import SiglipTokenizer

    folder = root / "siglip"
    folder.mkdir(exist_ok=True)
    shutil.copy(FIXTURE / "siglip_text_config.json", folder / "config.json")
    shutil.copy(FIXTURE / "text_encoder.safetensors", folder / "model.safetensors")
    SiglipTokenizer(vocab_file=str(FIXTURE / "spiece.model"), model_max_length=16).save_pretrained(folder)
    return folder


def convert_fixture(root: Path) -> Path:
    """`pano3d convert panst3r` of the fixture checkpoint with the tiny DINOv2 config, SigLIP tower
    and `CLASSES`, into root/model (needs transformers and sentencepiece)."""
    from pano3d.cli.main import main

    classes = root / "classes.txt"
    classes.write_text("\n".join(CLASSES) + "\n")
    out = root / "model"
    args = ["convert", "panst3r", str(FIXTURE / "checkpoint.pth"), str(out),
            "--dinov2", str(dinov2_config_folder(root)), "--text-encoder", str(siglip_folder(root)),
            "--classes", str(classes)]  # fmt: skip
    assert main(args) == 0
    return out


@functools.cache
def fixture_model(portrait: str = "official"):
    """The fixture checkpoint converted in memory, with the official class embeddings."""
    import dataclasses
    import tempfile

    from pano3d.convert.panst3r import convert_checkpoint
    from pano3d.convert.safe_load import load_checkpoint
    from pano3d.panst3r.model import PanSt3R

    embeddings = scene("land6")["trace"]["TextEncoder/0/out"]
    with tempfile.TemporaryDirectory() as tmp:
        config, state = convert_checkpoint(
            load_checkpoint(FIXTURE / "checkpoint.pth"),
            dinov2_config_folder(Path(tmp)),
            lambda kind: (list(CLASSES), embeddings),
        )
    model = PanSt3R(dataclasses.replace(config, portrait=portrait))
    model.load_state_dict(state)
    return model.eval()
