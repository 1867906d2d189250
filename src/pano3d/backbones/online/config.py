"""Typed configuration and presets of the online memory backbone (MUSt3R architecture).

    cfg = online_preset("small")            # or "tiny", "base", "official_224", "official_512"
    cfg = from_dict(OnlineBackboneConfig, {"preset": "tiny", "dec_depth": 3})

Parameter counts of the presets (from `OnlineBackbone(cfg)` on the meta device; see
docs/backbones.md for the command): official_224 / official_512 are exactly the released
MUSt3R models: encoder 303,098,880 + decoder 120,331,264.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pano3d.backbones.presets import preset_config
from pano3d.errors import UserError

FeedbackType = Literal["single_mlp", "single_linear", "none"]
MemoryMode = Literal["kv", "norm_y", "raw"]
PointmapActivation = Literal["norm_exp", "linear"]

# channels of the linear head per pixel: [0:3] global points, [3:6] local points, [6] confidence
HEAD_CHANNELS = 7


@dataclass
class OnlineBackboneConfig:
    """Encoder (CroCo ViT) + memory decoder (MUSt3R) + linear pointmap head.

    img_size is the (longest-side) resolution the weights were trained at; any size that is a
    multiple of `patch_size` runs. `feedback` is the memory feedback MLP applied after each update
    pass; `memory_mode` is how memory tokens are cached (all three give the same outputs; `kv`
    caches the projected keys / values and is the fastest).
    """

    preset: str = "custom"
    img_size: int = 224
    patch_size: int = 16
    enc_embed_dim: int = 1024
    enc_depth: int = 24
    enc_num_heads: int = 16
    dec_embed_dim: int = 768
    dec_depth: int = 12
    dec_num_heads: int = 12
    mlp_ratio: float = 4.0
    feedback: FeedbackType = "single_mlp"
    memory_mode: MemoryMode = "kv"
    pointmap_activation: PointmapActivation = "norm_exp"
    rope_base: float = 100.0
    rope_f0: float = 1.0
    image_tokens: str = ""
    correspondence_bias: float = 0.0

    @property
    def head_output_dim(self) -> int:
        return self.patch_size * self.patch_size * HEAD_CHANNELS

    def validate(self) -> None:
        for name in (
            "img_size",
            "patch_size",
            "enc_embed_dim",
            "enc_depth",
            "enc_num_heads",
            "dec_embed_dim",
            "dec_depth",
            "dec_num_heads",
        ):
            if getattr(self, name) <= 0:
                raise UserError(f"config key '{name}' must be positive, got {getattr(self, name)}")
        for dim, heads, part in (
            (self.enc_embed_dim, self.enc_num_heads, "enc"),
            (self.dec_embed_dim, self.dec_num_heads, "dec"),
        ):
            if dim % heads:
                raise UserError(
                    f"config key '{part}_embed_dim' ({dim}) must be divisible by '{part}_num_heads' ({heads})"
                )
            if (dim // heads) % 4:
                raise UserError(
                    f"config '{part}': head dim {dim // heads} must be divisible by 4 for 2D RoPE; "
                    f"change '{part}_embed_dim' or '{part}_num_heads'"
                )
        if self.img_size % self.patch_size:
            raise UserError(
                f"config key 'img_size' ({self.img_size}) must be a multiple of "
                f"'patch_size' ({self.patch_size})"
            )
        if self.rope_f0 != 1.0:
            # pano3d.layers.RoPE2D does not apply a frequency scale yet; refuse instead of computing wrongly
            raise UserError(
                f"config key 'rope_f0' = {self.rope_f0} is not supported yet "
                "(only 1.0, i.e. pos_embed 'RoPE100')"
            )
        if self.mlp_ratio <= 0:
            raise UserError(f"config key 'mlp_ratio' must be positive, got {self.mlp_ratio}")
        if self.correspondence_bias < 0 or (self.correspondence_bias and not self.image_tokens):
            raise UserError(
                "config key 'correspondence_bias' must be >= 0 and needs 'image_tokens' (its descriptors), "
                f"got {self.correspondence_bias} with image_tokens {self.image_tokens!r}"
            )
        if self.image_tokens not in ("", "efficientnet_lite0"):
            raise UserError(
                "config key 'image_tokens' must be '' (off) or 'efficientnet_lite0', "
                f"got {self.image_tokens!r}"
            )


_PRESETS: dict[str, dict] = {
    # unit tests and smoke runs
    "tiny": dict(
        img_size=64,
        enc_embed_dim=64,
        enc_depth=2,
        enc_num_heads=4,
        dec_embed_dim=64,
        dec_depth=2,
        dec_num_heads=4,
    ),
    # embedded default, trainable on a CPU
    "small": dict(
        img_size=224,
        enc_embed_dim=192,
        enc_depth=6,
        enc_num_heads=3,
        dec_embed_dim=192,
        dec_depth=6,
        dec_num_heads=3,
    ),
    # a GPU-sized model (ViT-S encoder, ViT-S-wide decoder)
    "base": dict(
        img_size=224,
        enc_embed_dim=384,
        enc_depth=12,
        enc_num_heads=6,
        dec_embed_dim=384,
        dec_depth=12,
        dec_num_heads=6,
    ),
    # the released MUSt3R architecture (ViT-L/16 encoder, ViT-B decoder, single_mlp feedback, kv memory)
    "official_224": dict(img_size=224),
    "official_512": dict(img_size=512),
}

PRESET_NAMES = tuple(_PRESETS)
_CONFIGS = {name: OnlineBackboneConfig(preset=name, **sizes) for name, sizes in _PRESETS.items()}


def online_preset(name: str, **overrides) -> OnlineBackboneConfig:
    """A fresh copy of the named preset (`PRESET_NAMES`), with optional field overrides."""
    return preset_config("online backbone", _CONFIGS, name, overrides)
