"""Convert an official PanSt3R `.pth` (naver/panst3r) into a pano3d model folder.

The file is `{"weights": PanSt3R.state_dict(), "args": Namespace(...), "epoch": int}`; it is read
without executing pickled code (`pano3d.convert.safe_load`). The four constructor strings
(`must3r_encoder`, `must3r_decoder`, `dino_encoder`, `panoptic_decoder`, the last with nested
`InputMixer(...)` / `PixelShuffleUpscaler(...)` / `LoftUpUpscaler(...)`) are parsed, never
evaluated, into a `PanSt3RConfig`. Every key is mapped (`must3r_encoder.*` -> `backbone.encoder.*`,
`must3r_decoder.*` -> `backbone.decoder.*`, DINOv2 attention keys of either transformers spelling
-> the 4.x spelling, the rest unchanged); missing / unexpected keys or wrong shapes are refused.

DINOv2: its architecture is not in the args (`DinoV2Encoder()` names facebook/dinov2-large), so it
comes from `--dinov2 HF_DIR/config.json`, or the dinov2-large values without it. Its weights come
from the checkpoint when it holds them (then HF_DIR may contain only config.json), else from
HF_DIR/model.safetensors. Class embeddings of the chosen class set are computed with the text
tower in `--text-encoder HF_DIR` and stored, so predicting needs no text model.

The released PanSt3R weights are licensed for non-commercial use only (CC BY-NC-SA 4.0, see
naver/panst3r); the folder's provenance says so. pano3d never ships them.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path
from typing import Any

import torch

from pano3d.backbones.io import describe_key_mismatch, save_backbone_folder
from pano3d.classes.class_set import load_class_set
from pano3d.config import to_dict
from pano3d.convert.must3r import config_from_constructors
from pano3d.convert.safe_load import load_checkpoint, parse_constructor
from pano3d.errors import UserError
from pano3d.panst3r.config import (
    Dinov2Config,
    InputMixerConfig,
    PanopticDecoderConfig,
    PanSt3RConfig,
    UpscalerConfig,
)
from pano3d.panst3r.dinov2 import canonical_dinov2_keys
from pano3d.panst3r.model import ARCHITECTURE, PanSt3R
from pano3d.text.panst3r_tower import embed_class_names
from pano3d.utils.atomic import check_replaceable_dir

LICENCE = (
    "PanSt3R weights (naver/panst3r) are licensed for non-commercial use only (CC BY-NC-SA 4.0); "
    "do not redistribute them or use them commercially"
)
_PREFIXES = (("must3r_encoder.", "backbone.encoder."), ("must3r_decoder.", "backbone.decoder."))
_CONSTANTS = {"nn.GELU": "gelu", "torch.nn.GELU": "gelu", "GELU": "gelu"}
_DECODER_ARGS = {
    "input_mixer", "upscaler", "fpn_dim", "hidden_dim", "mask_dim", "ff_dim", "num_queries", "num_heads",
    "dec_layers", "text_encoder", "fixed_vocab", "label_mode", "two_stage", "landscape_only",
    "deep_supervision",
}  # fmt: skip
_MIXER_ARGS = {"img_size", "patch_size", "in_dim", "hidden_dim", "num_heads", "num_layers", "ff_dim_mult"}
_PIXEL_SHUFFLE_ARGS = {"input_dim", "patch_size", "hidden_dim_factor", "fp_dim", "fp_activation"}
_LOFTUP_ARGS = {
    "input_dim", "dim", "output_stride", "patch_size", "color_feats", "n_freqs", "num_heads", "num_layers",
    "lr_pe_type",
}  # fmt: skip
_DINO_ARGS = {"dino_model", "output_stride", "landscape_only"}


def parse_nested_constructor(text: str, allowed: set[str], where: str) -> tuple[str, dict[str, Any]]:
    """Like `parse_constructor`, but keyword values may themselves be constructor calls of
    `allowed` classes; those become (name, kwargs) tuples. Nothing is evaluated."""
    try:
        tree = ast.parse(str(text).strip(), mode="eval")
    except SyntaxError as exc:
        raise UserError(f"{where}: cannot parse constructor string {text!r}: {exc.msg}") from None
    nested: dict[str, Any] = {}
    if isinstance(tree.body, ast.Call):
        for keyword in tree.body.keywords:
            if isinstance(keyword.value, ast.Call):
                placeholder = f"__nested_{len(nested)}"
                nested[placeholder] = parse_nested_constructor(
                    ast.unparse(keyword.value), allowed, f"{where}.{keyword.arg}"
                )
                keyword.value = ast.Name(id=placeholder)
    return parse_constructor(ast.unparse(tree), allowed, where, {**_CONSTANTS, **nested})


def _only(kwargs: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise UserError(f"{where}: unsupported arguments {', '.join(unknown)}")


def _require(value: Any, expected: Any, what: str) -> None:
    if value != expected:
        raise UserError(f"{what} = {value!r} is not supported (only {expected!r})")


def decoder_config_from_constructor(text: str) -> PanopticDecoderConfig:
    """The `panoptic_decoder` constructor string -> `PanopticDecoderConfig`."""
    where = "checkpoint args.panoptic_decoder"
    allowed = {"PanopticDecoder", "InputMixer", "PixelShuffleUpscaler", "LoftUpUpscaler"}
    name, kw = parse_nested_constructor(text, allowed, where)
    _require(name, "PanopticDecoder", f"{where} class")
    _only(kw, _DECODER_ARGS, where)
    _require(kw.get("label_mode", "sigmoid"), "sigmoid", f"{where} label_mode")
    _require(kw.get("two_stage", False), False, f"{where} two_stage")
    _require(kw.get("landscape_only", True), True, f"{where} landscape_only")
    hidden = int(kw.get("hidden_dim", 768))
    _require(list(kw.get("fpn_dim", [768])), [hidden], f"{where} fpn_dim (one level of hidden_dim)")
    text_encoder = kw.get("text_encoder", "siglip")
    if text_encoder not in ("siglip", "siglip2", "clip"):
        raise UserError(f"{where}: text_encoder {text_encoder!r} is not supported")
    mixer = None
    if kw.get("input_mixer") is not None:
        mname, mkw = kw["input_mixer"]
        _require(mname, "InputMixer", f"{where}.input_mixer class")
        _only(mkw, _MIXER_ARGS, f"{where}.input_mixer")
        _require(mkw.get("patch_size", 16), 16, f"{where}.input_mixer patch_size")
        mixer = InputMixerConfig(
            int(mkw["hidden_dim"]), int(mkw.get("num_heads", 12)), int(mkw.get("num_layers", 3)),
            float(mkw.get("ff_dim_mult", 4)),
        )  # fmt: skip
    if not isinstance(kw.get("upscaler"), tuple):
        raise UserError(f"{where}: an upscaler constructor is required")
    uname, ukw = kw["upscaler"]
    if uname == "PixelShuffleUpscaler":
        _only(ukw, _PIXEL_SHUFFLE_ARGS, f"{where}.upscaler")
        _require(ukw.get("fp_activation", "gelu"), "gelu", f"{where}.upscaler fp_activation")
        upscaler = UpscalerConfig(
            "pixel_shuffle",
            list(ukw.get("fp_dim", [768, 512, 384, 256])),
            float(ukw.get("hidden_dim_factor", 4)),
        )
    else:
        _only(ukw, _LOFTUP_ARGS, f"{where}.upscaler")
        _require(ukw.get("color_feats", True), True, f"{where}.upscaler color_feats")
        _require(ukw.get("lr_pe_type", "sine"), "sine", f"{where}.upscaler lr_pe_type")
        upscaler = UpscalerConfig(
            "loftup", dim=int(ukw["dim"]), output_stride=int(ukw.get("output_stride", 2)),
            n_freqs=int(ukw.get("n_freqs", 20)), num_heads=int(ukw.get("num_heads", 4)),
            num_layers=int(ukw.get("num_layers", 2)),
        )  # fmt: skip
    for part, args in (("upscaler", ukw), ("input_mixer", kw["input_mixer"][1] if mixer else {})):
        _require(args.get("patch_size", 16), 16, f"{where}.{part} patch_size")
    return PanopticDecoderConfig(
        input_mixer=mixer, upscaler=upscaler, hidden_dim=hidden, mask_dim=int(kw.get("mask_dim", 256)),
        ff_dim=int(kw.get("ff_dim", 2048)), num_queries=int(kw.get("num_queries", 200)),
        num_heads=int(kw.get("num_heads", 8)), dec_layers=int(kw.get("dec_layers", 6)),
        text_encoder=text_encoder, lang_dim=512 if text_encoder == "clip" else 768,
    )  # fmt: skip


def dinov2_config_from_folder(folder: str | Path | None) -> Dinov2Config:
    """HF DINOv2 `config.json` -> `Dinov2Config` (None: facebook/dinov2-large)."""
    if folder is None:
        return Dinov2Config()
    path = Path(folder) / "config.json"
    try:
        hf = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"cannot read the DINOv2 config {path}: {exc}") from None
    if not isinstance(hf, dict) or hf.get("model_type", "dinov2") != "dinov2":
        raise UserError(f"{path}: not a plain DINOv2 config (model_type {hf.get('model_type')!r})")
    if hf.get("use_swiglu_ffn", False):
        raise UserError(f"{path}: SwiGLU DINOv2 (giant) is not supported")
    if hf.get("hidden_act", "gelu") != "gelu":
        raise UserError(f"{path}: hidden_act {hf.get('hidden_act')!r} is not supported (only gelu)")
    keys = ("hidden_size", "num_hidden_layers", "num_attention_heads", "mlp_ratio", "patch_size",
            "image_size", "layer_norm_eps", "qkv_bias", "layerscale_value")  # fmt: skip
    defaults = to_dict(Dinov2Config())
    try:
        return Dinov2Config(**{k: type(defaults[k])(hf.get(k, defaults[k])) for k in keys})
    except (TypeError, ValueError) as exc:
        raise UserError(f"{path}: {exc}") from None


def _dinov2_state_from_folder(folder: Path | None) -> dict[str, torch.Tensor]:
    if folder is None or not (folder / "model.safetensors").is_file():
        raise UserError(
            "the checkpoint holds no DINOv2 weights: give --dinov2 a Hugging Face dinov2 folder "
            "with config.json and model.safetensors"
        )
    from safetensors.torch import load_file

    state = load_file(str(folder / "model.safetensors"))
    state = {k.removeprefix("dinov2."): v for k, v in state.items() if not k.startswith("pooler")}
    return {f"dino_encoder.dinov2.{k}": v for k, v in state.items()}


def map_weights(weights: dict, dinov2_folder: Path | None) -> dict[str, torch.Tensor]:
    """Official state dict -> PanSt3R state dict (without class_embeddings)."""
    state: dict[str, torch.Tensor] = {}
    for key, value in weights.items():
        if not isinstance(value, torch.Tensor):
            raise UserError(f"checkpoint 'weights' entry {key!r} is not a tensor")
        for old, new in _PREFIXES:
            if key.startswith(old):
                key = new + key[len(old) :]
        state[key] = value
    if not any(k.startswith("dino_encoder.") for k in state):
        state.update(_dinov2_state_from_folder(dinov2_folder))
    return canonical_dinov2_keys(state)


def convert_checkpoint(
    checkpoint: Any,
    dinov2_folder: str | Path | None = None,
    embed=None,
    text_encoder_folder: str | Path | None = None,
) -> tuple[PanSt3RConfig, dict[str, torch.Tensor]]:
    """Loaded official checkpoint -> (config, state dict), validated key by key and shape by shape.

    embed: optional callable text-encoder kind -> (class names, (C, lang_dim) embeddings);
    text_encoder_folder: recorded in the config (for `--classes` / `query` later)."""
    if not isinstance(checkpoint, dict) or not {"weights", "args"} <= set(checkpoint):
        keys = sorted(checkpoint) if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise UserError(f"not a PanSt3R checkpoint: expected keys 'weights', 'args', found {keys}")
    args = checkpoint["args"]
    get = args.get if isinstance(args, dict) else lambda k, d=None: getattr(args, k, d)
    texts = {k: get(k) for k in ("must3r_encoder", "must3r_decoder", "dino_encoder", "panoptic_decoder")}
    missing = [k for k, v in texts.items() if not isinstance(v, str)]
    if missing:
        raise UserError(f"checkpoint 'args' lacks the constructor strings {', '.join(missing)}")
    backbone = config_from_constructors(texts["must3r_encoder"], texts["must3r_decoder"])
    backbone.memory_mode = "kv"  # same outputs as the official norm_y, faster
    _, dino_kw = parse_constructor(texts["dino_encoder"], {"DinoV2Encoder"}, "checkpoint args.dino_encoder")
    _only(dino_kw, _DINO_ARGS, "checkpoint args.dino_encoder")
    _require(dino_kw.get("landscape_only", True), True, "checkpoint args.dino_encoder landscape_only")
    _require(
        dino_kw.get("output_stride", 16), backbone.patch_size, "checkpoint args.dino_encoder output_stride"
    )
    folder = Path(dinov2_folder) if dinov2_folder is not None else None
    postprocess = get("postprocess_default", "standard_v2")
    if postprocess not in ("standard_v1", "standard_v2", "qubo"):
        postprocess = "standard_v2"
    decoder = decoder_config_from_constructor(texts["panoptic_decoder"])
    names, embeddings = embed(decoder.text_encoder) if embed is not None else ([], None)
    config = PanSt3RConfig(
        backbone=backbone,
        dinov2=dinov2_config_from_folder(folder),
        decoder=decoder,
        class_names=names,
        portrait="official",
        postprocess=postprocess,
        text_encoder_folder=str(Path(text_encoder_folder).resolve()) if text_encoder_folder else "",
    )
    config.validate()
    weights = checkpoint["weights"]
    if not isinstance(weights, dict):
        raise UserError("checkpoint 'weights' is not a state dict")
    state = map_weights(weights, folder)
    if embeddings is None:
        embeddings = torch.zeros(0, config.decoder.lang_dim)
    state["class_embeddings"] = embeddings.float()
    with torch.device("meta"):
        reference = PanSt3R(config).state_dict()
    missing = [k for k in reference if k not in state]
    unexpected = [k for k in state if k not in reference]
    wrong = [f"{k} {tuple(state[k].shape)} (expected {tuple(v.shape)})" for k, v in reference.items()
             if k in state and state[k].shape != v.shape]  # fmt: skip
    where = "checkpoint"
    if any(k.startswith("dino_encoder.") for k in [*missing, *unexpected, *(w.split()[0] for w in wrong)]):
        size = "the --dinov2 config" if folder is not None else "dinov2-large (no --dinov2 given)"
        where = f"checkpoint (DINOv2 architecture from {size})"
    if missing or unexpected:
        raise UserError(describe_key_mismatch(missing, unexpected, where))
    if wrong:
        raise UserError(
            f"{where}: tensor shapes do not match the constructor strings: {'; '.join(wrong[:8])}"
        )
    return config, state


def convert_panst3r(
    src: str | Path,
    out: str | Path,
    dinov2_folder: str | Path | None = None,
    text_encoder_folder: str | Path | None = None,
    classes: str | Path | None = None,
) -> Path:
    """Official PanSt3R `.pth` -> model folder `out/` (config.json + model.safetensors), atomically.

    classes: a class set name or class file (default scannetpp100); used only with a text encoder
    (without one the folder holds no class embeddings and predicting asks for them)."""
    check_replaceable_dir(out, ("model.safetensors",), "a model folder", keep=(src,))
    checkpoint = load_checkpoint(src)
    if classes is not None and text_encoder_folder is None:
        raise UserError("--classes needs --text-encoder (the folder of the text model that embeds them)")
    embed = None
    if text_encoder_folder is not None:
        def embed(kind: str) -> tuple[list[str], torch.Tensor]:
            names = list(load_class_set(classes or "scannetpp100").names)
            return names, embed_class_names(text_encoder_folder, names, kind)

    config, state = convert_checkpoint(checkpoint, dinov2_folder, embed, text_encoder_folder)
    provenance = {
        "source": f"official PanSt3R checkpoint {Path(src).name} (naver/panst3r)",
        "epoch": checkpoint.get("epoch"),
        "licence": LICENCE,
        "text_encoder": str(text_encoder_folder) if text_encoder_folder else None,
    }
    return save_backbone_folder(state, config, out, ARCHITECTURE, provenance=provenance)
