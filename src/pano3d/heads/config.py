"""Sizes and options of the Pano3D head (feature bridge, upscaler, mask decoder, class head)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pano3d.errors import UserError

FeatureMode = Literal["E+F", "E", "F"]
ClassHeadKind = Literal["text", "dense"]


@dataclass
class HeadConfig:
    """Defaults are the paper's decoder: 9 layers, 256-d, 8 heads, FFN 2048, 100 queries.

    feature_mode:  which backbone features feed the bridge: encoder E, decoder F or both (paper).
    grad_scale:    gamma, the factor on segmentation gradients entering the geometry decoder via F.
    class_head:    "text" = cosine similarity to a frozen text-embedding matrix (open vocabulary);
                   "dense" = a learnable linear classifier (the paper's ablation).
    num_classes / text_dim: size of the class matrix C (num_classes, text_dim).
    class_names:   the names behind the rows of C (empty = placeholder names class_0 ...).
    thing_classes: per class, True = countable thing, False = stuff (empty = all things).
    text_encoder:  spec of the text encoder that produced C (see `pano3d.text.encoders`).
    text_template: prompt template the names were embedded with ("{}" = the bare name).
    logit_scale_init: initial log temperature of the text head; log(1 / 0.07) as in CLIP.
    frame_embedding: add a learned per-frame embedding to the tokens (off: frames are a set).
    stem_channels: width of the optional convolutional stem whose stride-8 / stride-4 maps are
                   added to the upscaler stages (`heads.pixel_stem`; 0 = off, the paper's head).
    image_backbone: "" (off, the paper's head) or "efficientnet_lite0": a CNN whose features are
                   added to the bridge tokens and the upscaler stages (`heads.image_features`).
    dense_aux:     add per-pixel class / instance-embedding read-outs of the mask features
                   (`heads.dense_aux`), used by the dense auxiliary losses (off in the paper).
    dense_embed_dim: width of the per-pixel instance embedding of `dense_aux`.
    """

    bridge_hidden_dim: int = 1024
    hidden_dim: int = 256
    mask_dim: int = 256
    num_heads: int = 8
    ffn_dim: int = 2048
    num_layers: int = 9
    num_queries: int = 100
    feature_mode: FeatureMode = "E+F"
    grad_scale: float = 0.1
    class_head: ClassHeadKind = "text"
    num_classes: int = 20
    text_dim: int = 384
    class_names: list[str] = field(default_factory=list)
    thing_classes: list[bool] = field(default_factory=list)
    text_encoder: str = ""
    text_template: str = "{}"
    logit_scale_init: float = math.log(1 / 0.07)
    frame_embedding: bool = False
    max_frames: int = 256
    stem_channels: int = 0
    image_backbone: str = ""
    dense_aux: bool = False
    dense_embed_dim: int = 16

    def validate(self) -> None:
        positive = ["bridge_hidden_dim", "hidden_dim", "mask_dim", "num_heads", "ffn_dim", "num_queries"]
        positive += ["num_classes", "text_dim", "max_frames"]
        for key in positive:
            if getattr(self, key) < 1:
                raise UserError(f"head config: {key} must be >= 1, got {getattr(self, key)}")
        if self.stem_channels < 0:
            raise UserError(f"head config: stem_channels must be >= 0 (0 = off), got {self.stem_channels}")
        if self.image_backbone not in ("", "efficientnet_lite0"):
            raise UserError(
                "head config: image_backbone must be '' (off) or 'efficientnet_lite0', "
                f"got {self.image_backbone!r}"
            )
        if self.dense_embed_dim < 1:
            raise UserError(f"head config: dense_embed_dim must be >= 1, got {self.dense_embed_dim}")
        if self.dense_aux and self.class_head != "text":
            raise UserError("head config: dense_aux needs the text class head (it reads the class matrix C)")
        if self.num_layers < 0:
            raise UserError(f"head config: num_layers must be >= 0, got {self.num_layers}")
        if self.hidden_dim % self.num_heads:
            raise UserError(
                f"head config: hidden_dim={self.hidden_dim} must be a multiple of num_heads={self.num_heads}"
            )
        if self.hidden_dim % 4:
            raise UserError(
                f"head config: hidden_dim={self.hidden_dim} must be divisible by 4 (sine encoding)"
            )
        if self.grad_scale < 0:
            raise UserError(f"head config: grad_scale must be >= 0, got {self.grad_scale}")
        if self.class_names and len(self.class_names) != self.num_classes:
            raise UserError(
                f"head config: {len(self.class_names)} class_names given but num_classes={self.num_classes}; "
                "give one name per class or none"
            )
        if self.thing_classes and len(self.thing_classes) != self.num_classes:
            raise UserError(
                f"head config: {len(self.thing_classes)} thing_classes given but "
                f"num_classes={self.num_classes}; give one flag per class or none"
            )
        if "{}" not in self.text_template:
            raise UserError(f"head config: text_template {self.text_template!r} must contain '{{}}'")
