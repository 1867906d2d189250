"""Convert an official MUSt3R `.pth` checkpoint into a pano3d model folder.

The `.pth` is `{"encoder": state_dict, "decoder": state_dict, "args": Namespace(encoder=str,
decoder=str), ...}`. The constructor strings are parsed (never evaluated) into an
`OnlineBackboneConfig`; the two state dicts become `encoder.*` / `decoder.*` of `OnlineBackbone`,
checked key by key and shape by shape against the architecture. Training-only constructor
arguments (memory dropout, masks) are ignored, as the official loader does.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from pano3d.backbones.io import describe_key_mismatch, save_backbone_folder
from pano3d.backbones.online.config import HEAD_CHANNELS, OnlineBackboneConfig
from pano3d.backbones.online.model import ARCHITECTURE, OnlineBackbone
from pano3d.convert.safe_load import load_checkpoint, parse_constructor
from pano3d.errors import UserError
from pano3d.utils.atomic import check_replaceable_dir

ENCODER_CLASSES = frozenset({"Dust3rEncoder"})
DECODER_CLASSES = frozenset({"MUSt3R", "CausalMUSt3R"})
_CONSTANTS = {
    "ActivationType.NORM_EXP": "norm_exp",
    "ActivationType.LINEAR": "linear",
    "CachedDecoderBlock": "CachedDecoderBlock",
}
# official constructor defaults (must3r 0c0d76b)
_ENCODER_DEFAULTS = dict(
    img_size=(224, 224),
    patch_size=16,
    embed_dim=1024,
    depth=24,
    num_heads=16,
    mlp_ratio=4,
    patch_embed="PatchEmbedDust3R",
    pos_embed="RoPE100",
)
_DECODER_DEFAULTS = dict(
    img_size=(224, 224),
    enc_embed_dim=1024,
    patch_size=16,
    embed_dim=768,
    output_dim=1792,
    depth=12,
    num_heads=12,
    mlp_ratio=4,
    pos_embed="RoPE100",
    landscape_only=True,
    head="Linear",
    feedback_type=None,
    memory_mode="norm_y",
    pointmaps_activation="norm_exp",
    block_type="CachedDecoderBlock",
)
_TRAINING_ONLY = frozenset(
    {"protected_imgs", "mem_dropout", "dropout_mode", "use_xformers_mask", "use_mem_mask"}
)


def _check_kwargs(kwargs: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise UserError(
            f"{where}: unsupported constructor arguments {', '.join(unknown)}; "
            f"supported: {', '.join(sorted(allowed))}"
        )


def _parse_rope(name: Any, where: str) -> tuple[float, float]:
    match = re.fullmatch(r"RoPE(\d+(?:\.\d+)?)(?:_(\d+(?:\.\d+)?):(\d+(?:\.\d+)?))?", str(name))
    if not match:
        raise UserError(
            f"{where}: pos_embed {name!r} is not supported; expected 'RoPE<freq>' or 'RoPE<freq>_<a>:<b>'"
        )
    base = float(match.group(1))
    f0 = float(match.group(2)) / float(match.group(3)) if match.group(2) else 1.0
    return base, f0


def _img_size(value: Any, where: str) -> int:
    size = value if isinstance(value, int) else (tuple(value) if isinstance(value, (tuple, list)) else None)
    if isinstance(size, tuple):
        if len(size) != 2 or not all(isinstance(v, int) for v in size):
            raise UserError(f"{where}: img_size must be an int or (h, w), got {value!r}")
        size = max(size)
    if not isinstance(size, int):
        raise UserError(f"{where}: img_size must be an int or (h, w), got {value!r}")
    return size


def config_from_constructors(encoder_text: str, decoder_text: str) -> OnlineBackboneConfig:
    """Official constructor strings -> `OnlineBackboneConfig` (UserError for anything unsupported)."""
    enc_where, dec_where = "checkpoint args.encoder", "checkpoint args.decoder"
    _, enc_kwargs = parse_constructor(encoder_text, ENCODER_CLASSES, enc_where, _CONSTANTS)
    _, dec_kwargs = parse_constructor(decoder_text, DECODER_CLASSES, dec_where, _CONSTANTS)
    _check_kwargs(enc_kwargs, set(_ENCODER_DEFAULTS), enc_where)
    _check_kwargs(dec_kwargs, set(_DECODER_DEFAULTS) | _TRAINING_ONLY, dec_where)
    enc = {**_ENCODER_DEFAULTS, **enc_kwargs}
    dec = {**_DECODER_DEFAULTS, **dec_kwargs}

    if enc["patch_embed"] not in ("PatchEmbedDust3R", "ManyAR_PatchEmbed"):
        raise UserError(f"{enc_where}: patch_embed {enc['patch_embed']!r} is not supported")
    if dec["head"] != "Linear":
        raise UserError(f"{dec_where}: head {dec['head']!r} is not supported (only 'Linear')")
    if dec["block_type"] != "CachedDecoderBlock":
        raise UserError(f"{dec_where}: block_type {dec['block_type']!r} is not supported")
    feedback = dec["feedback_type"] or "none"
    if feedback not in ("single_mlp", "single_linear", "none"):
        raise UserError(f"{dec_where}: feedback_type {dec['feedback_type']!r} is not supported")
    if dec["memory_mode"] not in ("kv", "norm_y", "raw"):
        raise UserError(f"{dec_where}: memory_mode {dec['memory_mode']!r} is not supported")
    if dec["pointmaps_activation"] not in ("norm_exp", "linear"):
        raise UserError(f"{dec_where}: pointmaps_activation {dec['pointmaps_activation']!r} is not supported")
    for key, enc_key in (
        ("enc_embed_dim", "embed_dim"),
        ("patch_size", "patch_size"),
        ("mlp_ratio", "mlp_ratio"),
        ("pos_embed", "pos_embed"),
    ):
        if dec[key] != enc[enc_key]:
            raise UserError(
                f"checkpoint args: decoder {key}={dec[key]!r} differs from encoder "
                f"{enc_key}={enc[enc_key]!r}; this combination is not supported"
            )
    if dec["output_dim"] != dec["patch_size"] ** 2 * HEAD_CHANNELS:
        raise UserError(f"{dec_where}: output_dim {dec['output_dim']} must be patch_size^2 * {HEAD_CHANNELS}")
    rope_base, rope_f0 = _parse_rope(enc["pos_embed"], enc_where)
    config = OnlineBackboneConfig(
        preset="converted",
        img_size=_img_size(enc["img_size"], enc_where),
        patch_size=int(enc["patch_size"]),
        enc_embed_dim=int(enc["embed_dim"]),
        enc_depth=int(enc["depth"]),
        enc_num_heads=int(enc["num_heads"]),
        dec_embed_dim=int(dec["embed_dim"]),
        dec_depth=int(dec["depth"]),
        dec_num_heads=int(dec["num_heads"]),
        mlp_ratio=float(enc["mlp_ratio"]),
        feedback=feedback,
        memory_mode=dec["memory_mode"],
        pointmap_activation=dec["pointmaps_activation"],
        rope_base=rope_base,
        rope_f0=rope_f0,
    )
    config.validate()
    return config


def _namespace_field(args: Any, name: str) -> Any:
    value = args.get(name) if isinstance(args, dict) else getattr(args, name, None)
    if value is None:
        raise UserError(f"checkpoint 'args' has no '{name}' constructor string; is this a MUSt3R checkpoint?")
    return value


def convert_checkpoint(checkpoint: Any, memory_mode: str | None = None) -> tuple[OnlineBackboneConfig, dict]:
    """Loaded official checkpoint -> (config, OnlineBackbone state dict), validated."""
    if not isinstance(checkpoint, dict) or not {"encoder", "decoder", "args"} <= set(checkpoint):
        keys = sorted(checkpoint) if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise UserError(f"not a MUSt3R checkpoint: expected keys 'encoder', 'decoder', 'args', found {keys}")
    args = checkpoint["args"]
    config = config_from_constructors(_namespace_field(args, "encoder"), _namespace_field(args, "decoder"))
    if memory_mode is not None:
        if memory_mode not in ("kv", "norm_y", "raw"):
            raise UserError(f"memory mode {memory_mode!r} is not allowed; allowed: kv, norm_y, raw")
        config.memory_mode = memory_mode
    state: dict[str, torch.Tensor] = {}
    for part in ("encoder", "decoder"):
        part_state = checkpoint[part]
        if not isinstance(part_state, dict):
            raise UserError(f"checkpoint '{part}' is not a state dict")
        for key, value in part_state.items():
            if not isinstance(value, torch.Tensor):
                raise UserError(f"checkpoint '{part}' entry {key!r} is not a tensor")
            state[f"{part}.{key}"] = value
    with torch.device("meta"):
        reference = OnlineBackbone(config).state_dict()
    missing = [k for k in reference if k not in state]
    unexpected = [k for k in state if k not in reference]
    if missing or unexpected:
        raise UserError(describe_key_mismatch(missing, unexpected, "checkpoint"))
    wrong = [
        f"{k} {tuple(state[k].shape)} (expected {tuple(v.shape)})"
        for k, v in reference.items()
        if state[k].shape != v.shape
    ]
    if wrong:
        raise UserError(
            f"checkpoint: tensor shapes do not match its constructor arguments: {'; '.join(wrong[:8])}"
        )
    return config, state


def convert_must3r(src: str | Path, out: str | Path, memory_mode: str | None = None) -> Path:
    """Official MUSt3R `.pth` -> model folder `out/` (config.json + model.safetensors), atomically."""
    check_replaceable_dir(out, ("model.safetensors",), "a model folder", keep=(src,))
    checkpoint = load_checkpoint(src)
    config, state = convert_checkpoint(checkpoint, memory_mode)
    return save_backbone_folder(state, config, out, ARCHITECTURE)
