"""Sizes of the all-to-all backbone (Pi3 architecture) and its named presets.

`official` reproduces `pi3.models.pi3.Pi3()` exactly (958,696,732 parameters), so the official
checkpoint loads without renaming. `tiny`, `small` and `base` are smaller variants of the same
architecture for tests, experiments and training from scratch; no pretrained weights exist for them.
"""

from __future__ import annotations

from dataclasses import dataclass

from pano3d.backbones.presets import preset_config
from pano3d.errors import UserError


@dataclass
class AllToAllBackboneConfig:
    """Every size of the Pi3 architecture; defaults are the official Pi3 (large) values.

    Encoder (DINOv2 ViT with registers), decoder (alternating frame / global attention blocks),
    three head decoders (points, confidence, camera) that share one size, and the camera head.
    """

    patch_size: int = 14
    pos_embed_grid: int = 37  # the encoder's learned pos-embed covers a 37 x 37 patch grid (518 px)
    enc_embed_dim: int = 1024
    enc_depth: int = 24
    enc_num_heads: int = 16
    enc_mlp_ratio: float = 4.0
    enc_num_register_tokens: int = 4
    enc_layer_scale_init: float = 1.0
    dec_embed_dim: int = 1024
    dec_depth: int = 36
    dec_num_heads: int = 16
    dec_mlp_ratio: float = 4.0
    dec_num_register_tokens: int = 5
    dec_layer_scale_init: float = 0.01
    head_embed_dim: int = 1024
    head_depth: int = 5
    head_num_heads: int = 16
    head_mlp_ratio: float = 4.0
    point_out_dim: int = 1024  # output width of the point and confidence decoders
    camera_out_dim: int = 512  # output width of the camera decoder = width of the camera head
    rope_base: float = 100.0  # Pi3's RoPE frequency scale F0 is always 1 (`pos_type='rope100'`)

    def validate(self) -> None:
        checks = [
            ("enc_embed_dim", self.enc_embed_dim, self.enc_num_heads, "enc_num_heads", False),
            ("dec_embed_dim", self.dec_embed_dim, self.dec_num_heads, "dec_num_heads", True),
            ("head_embed_dim", self.head_embed_dim, self.head_num_heads, "head_num_heads", True),
        ]
        for dim_key, dim, heads, heads_key, uses_rope in checks:
            if heads < 1 or dim % heads:
                raise UserError(
                    f"all-to-all config: {dim_key}={dim} must be a positive multiple of {heads_key}={heads}"
                )
            if uses_rope and (dim // heads) % 4:
                raise UserError(
                    f"all-to-all config: {dim_key}/{heads_key} = {dim // heads} must be divisible by 4 "
                    "(2D RoPE rotates two halves of each head)"
                )
        positive = ["patch_size", "pos_embed_grid", "enc_depth", "dec_depth", "head_depth", "point_out_dim"]
        positive += ["camera_out_dim"]
        for key in positive:
            if getattr(self, key) < 1:
                raise UserError(f"all-to-all config: {key} must be >= 1, got {getattr(self, key)}")
        if self.enc_embed_dim != self.dec_embed_dim:
            raise UserError(
                f"all-to-all config: enc_embed_dim={self.enc_embed_dim} must equal dec_embed_dim="
                f"{self.dec_embed_dim} (Pi3 feeds the encoder tokens to the decoder without a projection)"
            )
        if self.dec_depth < 2:
            raise UserError("all-to-all config: dec_depth must be >= 2 (the heads read the last two layers)")


PRESETS: dict[str, AllToAllBackboneConfig] = {
    # for tests and smoke runs: ~0.8 M parameters
    "tiny": AllToAllBackboneConfig(
        enc_embed_dim=64,
        enc_depth=4,
        enc_num_heads=2,
        dec_embed_dim=64,
        dec_depth=4,
        dec_num_heads=2,
        head_embed_dim=64,
        head_depth=2,
        head_num_heads=2,
        point_out_dim=64,
        camera_out_dim=64,
    ),
    # ViT-S/14 encoder and Pi3's own "small" decoder size, heads shrunk to match
    "small": AllToAllBackboneConfig(
        enc_embed_dim=384,
        enc_depth=12,
        enc_num_heads=6,
        dec_embed_dim=384,
        dec_depth=24,
        dec_num_heads=6,
        head_embed_dim=384,
        head_depth=5,
        head_num_heads=6,
        point_out_dim=384,
        camera_out_dim=256,
    ),
    # ViT-B/14 encoder and Pi3's own "base" decoder size, heads shrunk to match
    "base": AllToAllBackboneConfig(
        enc_embed_dim=768,
        enc_depth=12,
        enc_num_heads=12,
        dec_embed_dim=768,
        dec_depth=24,
        dec_num_heads=12,
        head_embed_dim=768,
        head_depth=5,
        head_num_heads=12,
        point_out_dim=768,
        camera_out_dim=512,
    ),
    "official": AllToAllBackboneConfig(),
}


def all_to_all_preset(name: str, **overrides) -> AllToAllBackboneConfig:
    """A fresh copy of the named preset (`tiny`, `small`, `base`, `official`), with optional field
    overrides (the same call as `online_preset`)."""
    return preset_config("all-to-all", PRESETS, name, overrides)
