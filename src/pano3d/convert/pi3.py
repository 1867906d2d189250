"""Convert an official Pi3 `model.safetensors` into a pano3d model folder.

    convert_pi3(Path("Pi3/model.safetensors"), Path("models/pi3"))
    -> models/pi3/config.json      {"format": "pano3d-model", "version": 1, "architecture": "pi3",
                                    "config": <AllToAllBackboneConfig>}
       models/pi3/model.safetensors (same keys, shapes and dtype as the official file)

Every size is read off the tensor shapes, so the official checkpoint and smaller checkpoints of the
same architecture convert alike. Head counts are not visible in the shapes of blocks without
qk-norm; they follow the decoder's head width (read from its q-norm), which holds for the official
model (64) and the test fixture (16). Pass `config` to override the inference.

Only safetensors are read: pickled `.pt` / `.pth` files are never opened. The official Pi3 weights
are licensed CC BY-NC 4.0: pano3d does not ship them; users convert their own copy.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from pathlib import Path

import torch

from pano3d.backbones.all_to_all.config import AllToAllBackboneConfig
from pano3d.backbones.all_to_all.loading import ARCHITECTURE, check_state_dict
from pano3d.backbones.io import save_backbone_folder
from pano3d.errors import UserError
from pano3d.utils.atomic import check_replaceable_dir
from pano3d.utils.files import read_json

WEIGHTS_NAME = "model.safetensors"
HF_CONFIG_NAME = "config.json"
# keys whose shapes carry the sizes; a file without them is not a Pi3 checkpoint
REQUIRED_KEYS = (
    "encoder.patch_embed.proj.weight", "encoder.cls_token", "encoder.pos_embed",
    "encoder.blocks.0.mlp.fc1.weight", "register_token", "decoder.0.attn.q_norm.weight",
    "decoder.0.mlp.fc1.weight", "point_decoder.projects.weight", "point_decoder.blocks.0.mlp.fc1.weight",
    "point_decoder.linear_out.weight", "camera_decoder.linear_out.weight",
)  # fmt: skip


def _count_blocks(state: Mapping[str, torch.Tensor], prefix: str) -> int:
    pattern = re.compile(rf"^{re.escape(prefix)}(\d+)\.norm1\.weight$")
    indices = [int(m.group(1)) for key in state if (m := pattern.match(key))]
    return max(indices) + 1 if indices else 0


def _heads_for(dim: int, head_dim: int, what: str) -> int:
    if dim % head_dim:
        raise UserError(
            f"cannot infer the number of heads of the {what}: width {dim} is not a multiple of the "
            f"decoder head width {head_dim}; pass an explicit config to convert_pi3"
        )
    return dim // head_dim


def _rope_base_from_hf_config(config_path: Path) -> float | None:
    """The RoPE base from the Hugging Face `config.json` (`"pos_type": "rope100"`), if given there."""
    hf_config = read_json(config_path)
    pos_type = hf_config.get("pos_type") if isinstance(hf_config, dict) else None
    if pos_type is None:
        return None
    match = re.fullmatch(r"rope(\d+(?:\.\d+)?)", str(pos_type))
    if match is None:
        raise UserError(
            f"{config_path}: pos_type {pos_type!r} is not supported; only 'rope<base>' (e.g. rope100)"
        )
    return float(match.group(1))


def infer_pi3_config(state: Mapping[str, torch.Tensor], where: str = "checkpoint") -> AllToAllBackboneConfig:
    """Read every size of the Pi3 architecture off the tensor shapes of an official-layout state dict."""
    absent = [k for k in REQUIRED_KEYS if k not in state]
    if absent:
        raise UserError(
            f"{where} is not a Pi3 checkpoint: missing keys {', '.join(absent)}; "
            "pass the official Pi3 model.safetensors (Hugging Face yyfz233/Pi3)"
        )

    def shape(key: str) -> tuple[int, ...]:
        return tuple(state[key].shape)

    def stack(name: str, blocks: str, dim: int, label: str) -> dict[str, int | float]:
        """depth, heads and MLP ratio of the transformer stack whose blocks are `blocks<i>.`."""
        return {
            f"{name}_depth": _count_blocks(state, blocks),
            f"{name}_num_heads": _heads_for(dim, head_dim, label),
            f"{name}_mlp_ratio": shape(f"{blocks}0.mlp.fc1.weight")[0] / dim,
        }

    enc_dim = shape("encoder.cls_token")[-1]
    dec_dim = shape("register_token")[-1]
    head_dim = shape("decoder.0.attn.q_norm.weight")[0]
    head_embed_dim = shape("point_decoder.projects.weight")[0]
    grid = math.isqrt(shape("encoder.pos_embed")[1] - 1)
    if grid * grid != shape("encoder.pos_embed")[1] - 1:
        raise UserError(f"{where}: encoder.pos_embed {shape('encoder.pos_embed')} is not 1 + a square grid")
    registers = state.get("encoder.register_tokens")
    has_layer_scale = "encoder.blocks.0.ls1.gamma" in state
    dec_has_layer_scale = "decoder.0.ls1.gamma" in state
    return AllToAllBackboneConfig(
        patch_size=shape("encoder.patch_embed.proj.weight")[-1],
        pos_embed_grid=grid,
        enc_embed_dim=enc_dim,
        **stack("enc", "encoder.blocks.", enc_dim, "encoder"),
        enc_num_register_tokens=0 if registers is None else registers.shape[1],
        enc_layer_scale_init=1.0 if has_layer_scale else 0.0,
        dec_embed_dim=dec_dim,
        **stack("dec", "decoder.", dec_dim, "decoder"),
        dec_num_register_tokens=shape("register_token")[2],
        dec_layer_scale_init=0.01 if dec_has_layer_scale else 0.0,
        head_embed_dim=head_embed_dim,
        **stack("head", "point_decoder.blocks.", head_embed_dim, "head decoders"),
        point_out_dim=shape("point_decoder.linear_out.weight")[0],
        camera_out_dim=shape("camera_decoder.linear_out.weight")[0],
    )


def _resolve_source(src: Path) -> Path:
    src = Path(src)
    if src.is_dir():
        src = src / WEIGHTS_NAME
    if not src.is_file():
        raise UserError(f"Pi3 checkpoint not found: {src}; pass the official model.safetensors or its folder")
    if src.suffix != ".safetensors":
        raise UserError(
            f"{src}: only .safetensors checkpoints are read (pickled .pt/.pth files are never opened); "
            "download model.safetensors from the official Pi3 release"
        )
    return src


def convert_pi3(src: Path, out: Path, config: AllToAllBackboneConfig | None = None) -> None:
    """Official Pi3 `model.safetensors` (file or folder, optional HF `config.json` next to it) -> `out`.

    config: explicit sizes (skips the shape inference; the file is still checked against it).
    Raises `UserError` if the file is unreadable, not a Pi3 checkpoint, or its keys / shapes do not
    match (the message lists missing, unknown and mismatched keys). `out` is written atomically.
    """
    check_replaceable_dir(out, ("model.safetensors",), "a model folder", keep=(src,))
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights_path = _resolve_source(src)
    try:
        state = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"cannot read {weights_path} as safetensors: {exc}") from None
    if config is None:
        config = infer_pi3_config(state, where=str(weights_path))
        hf_config_path = weights_path.parent / HF_CONFIG_NAME
        rope_base = _rope_base_from_hf_config(hf_config_path) if hf_config_path.is_file() else None
        if rope_base is not None:
            config = dataclasses.replace(config, rope_base=rope_base)
    config.validate()
    check_state_dict(state, config, where=str(weights_path))
    save_backbone_folder(state, config, out, ARCHITECTURE)
