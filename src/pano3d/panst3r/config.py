"""Typed configuration of the PanSt3R model (MUSt3R backbone + DINOv2 + panoptic decoder).

    cfg = panst3r_preset("v1")          # released panst3r_v1_512_5ds architecture
    cfg = panst3r_preset("v2")          # released panst3r_v2_512_5ds architecture

The released architectures (naver/panst3r configs/base.yaml and base_v2.yaml): parameter counts
v1 878,891,009 (panoptic decoder 151,092,225), v2 805,574,387 (panoptic decoder 77,775,603),
DINOv2-L 304,368,640; checked on the meta device by tests/test_heads_panst3r_model.py.

`portrait` chooses how views taller than wide are handled (docs/panst3r.md, "Official quirks"):

* "official": exactly what the official code computes (needed for parity with released weights):
  DINOv2 runs on the transposed image and its tokens are concatenated, index by index, to MUSt3R
  tokens in the native grid order; the stride-16 feature, its sine position embedding and the
  v1 mask logits come out in the transposed (landscape) layout.
* "native": every branch's tokens in the native grid order, position embedding matching the
  tokens, mask logits in the native (H/2, W/2) layout. Default of models built from scratch.

Either way `PanSt3R.predict` hands out mask logits in the native layout (the official
post-processing resizes transposed v1 logits to (H, W) without transposing them back, which
distorts portrait segmentations; that step is corrected in both modes, see `official_layout`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from pano3d.backbones.online.config import OnlineBackboneConfig, online_preset
from pano3d.errors import UserError

PortraitMode = Literal["official", "native"]
UpscalerKind = Literal["pixel_shuffle", "loftup"]
TextEncoderKind = Literal["siglip", "siglip2", "clip"]
PostprocessKind = Literal["standard_v1", "standard_v2", "qubo"]


@dataclass
class Dinov2Config:
    """A plain Hugging Face `Dinov2Model` (no registers); defaults = facebook/dinov2-large."""

    hidden_size: int = 1024
    num_hidden_layers: int = 24
    num_attention_heads: int = 16
    mlp_ratio: float = 4.0
    patch_size: int = 14
    image_size: int = 518
    layer_norm_eps: float = 1e-6
    qkv_bias: bool = True
    layerscale_value: float = 1.0

    @property
    def pos_grid(self) -> int:
        return self.image_size // self.patch_size

    def validate(self) -> None:
        if self.hidden_size % self.num_attention_heads:
            raise UserError(
                f"dinov2 hidden_size {self.hidden_size} is not divisible by "
                f"num_attention_heads {self.num_attention_heads}"
            )


@dataclass
class InputMixerConfig:
    """v2 input mixer: Linear(in -> hidden), `num_layers` RoPE100 ViT blocks, LayerNorm."""

    hidden_dim: int = 768
    num_heads: int = 12
    num_layers: int = 3
    ff_dim_mult: float = 4.0


@dataclass
class UpscalerConfig:
    """pixel_shuffle (v1): fp_dim = [stride-16 dim, stride-8, stride-4, stride-2 (= mask_dim)],
    hidden_dim_factor; loftup (v2): dim (= mask_dim), output_stride, n_freqs, num_heads, num_layers."""

    kind: UpscalerKind = "pixel_shuffle"
    fp_dim: list[int] = field(default_factory=lambda: [768, 512, 384, 256])
    hidden_dim_factor: float = 4.0
    dim: int = 384
    output_stride: int = 2
    n_freqs: int = 20
    num_heads: int = 4
    num_layers: int = 2


@dataclass
class PanopticDecoderConfig:
    """Official `PanopticDecoder` arguments (sigmoid label mode only)."""

    input_mixer: InputMixerConfig | None = None
    upscaler: UpscalerConfig = field(default_factory=UpscalerConfig)
    hidden_dim: int = 768
    mask_dim: int = 256
    ff_dim: int = 2048
    num_queries: int = 200
    num_heads: int = 8
    dec_layers: int = 6
    text_encoder: TextEncoderKind = "siglip"
    lang_dim: int = 768


@dataclass
class PanSt3RConfig:
    """The whole PanSt3R model.

    class_names: the class set whose text embeddings the folder holds (`class_embeddings` buffer,
                 (C, lang_dim), L2-normalised); predicting needs no text model for these.
    postprocess: the checkpoint's `postprocess_default`.
    num_keyframes: default keyframes of the memory (linspace).
    text_encoder_folder: the local Hugging Face folder of the text tower the class embeddings came
                 from ("" if unknown); `--classes` and `query` use it.
    """

    backbone: OnlineBackboneConfig = field(default_factory=lambda: online_preset("official_512"))
    dinov2: Dinov2Config = field(default_factory=Dinov2Config)
    decoder: PanopticDecoderConfig = field(default_factory=PanopticDecoderConfig)
    class_names: list[str] = field(default_factory=list)
    portrait: PortraitMode = "native"
    postprocess: PostprocessKind = "standard_v2"
    num_keyframes: int = 8
    text_encoder_folder: str = ""

    @property
    def in_dim(self) -> int:
        """Channels of the concatenated tokens: MUSt3R encoder + decoder + DINOv2."""
        return self.backbone.enc_embed_dim + self.backbone.dec_embed_dim + self.dinov2.hidden_size

    def validate(self) -> None:
        self.backbone.validate()
        self.dinov2.validate()
        d = self.decoder
        if d.hidden_dim % d.num_heads:
            raise UserError(f"decoder hidden_dim {d.hidden_dim} is not divisible by num_heads {d.num_heads}")
        if d.upscaler.kind == "pixel_shuffle":
            if len(d.upscaler.fp_dim) != 4:
                raise UserError("decoder.upscaler.fp_dim must list 4 widths (strides 16, 8, 4, 2)")
            if d.upscaler.fp_dim[0] != d.hidden_dim or d.upscaler.fp_dim[3] != d.mask_dim:
                raise UserError(
                    "decoder.upscaler.fp_dim[0] must equal hidden_dim and fp_dim[3] mask_dim "
                    f"(got {d.upscaler.fp_dim}, hidden_dim {d.hidden_dim}, mask_dim {d.mask_dim})"
                )
        else:
            if d.input_mixer is None or d.input_mixer.hidden_dim != d.hidden_dim:
                raise UserError("the loftup upscaler needs an input mixer whose hidden_dim equals hidden_dim")
            if d.upscaler.dim != d.mask_dim:
                raise UserError(f"decoder.upscaler.dim {d.upscaler.dim} must equal mask_dim {d.mask_dim}")
        if self.num_keyframes < 1:
            raise UserError(f"num_keyframes must be >= 1, got {self.num_keyframes}")


def panst3r_preset(name: str, **overrides) -> PanSt3RConfig:
    """ "v1" / "v2": the released architectures (class_names empty, portrait "official")."""
    if name == "v1":
        decoder = PanopticDecoderConfig()
    elif name == "v2":
        decoder = PanopticDecoderConfig(
            input_mixer=InputMixerConfig(),
            upscaler=UpscalerConfig(kind="loftup", dim=384),
            mask_dim=384,
        )
    else:
        raise UserError(f"unknown PanSt3R preset {name!r}; allowed: v1, v2")
    cfg = PanSt3RConfig(decoder=decoder, portrait="official", **overrides)
    cfg.validate()
    return dataclasses.replace(cfg)
