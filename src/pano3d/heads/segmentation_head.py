"""The Pano3D segmentation head: feature bridge + upscaler + mask decoder + class head."""

from __future__ import annotations

import torch
from torch import nn

from pano3d.heads.bridge import FeatureBridge
from pano3d.heads.class_head import DenseClassHead, TextClassHead
from pano3d.heads.config import HeadConfig
from pano3d.heads.dense_aux import DenseAuxHead
from pano3d.heads.image_features import ImageFeatureBranch
from pano3d.heads.mask_decoder import MaskDecoder, SegmentationOutput
from pano3d.heads.pixel_stem import PixelStem


class Pano3DHead(nn.Module):
    """E (B, N, h, w, enc_dim), F (B, N, h, w, dec_dim) [, queries (B, K, D)] -> SegmentationOutput.

    With the optional stem (`config.stem_channels`) or image branch (`config.image_backbone`) the
    head also reads the images (B, N, 3, H, W);
    with `config.dense_aux` it adds per-pixel read-outs of the mask features in training mode.
    """

    def __init__(self, config: HeadConfig, enc_dim: int, dec_dim: int) -> None:
        super().__init__()
        config.validate()
        if config.class_head == "text":
            class_head: nn.Module = TextClassHead(
                config.hidden_dim, config.text_dim, config.num_classes, config.logit_scale_init
            )
        else:
            class_head = DenseClassHead(config.hidden_dim, config.num_classes)
        self.bridge = FeatureBridge(
            enc_dim,
            dec_dim,
            config.hidden_dim,
            config.mask_dim,
            config.bridge_hidden_dim,
            config.feature_mode,
            config.grad_scale,
        )
        self.decoder = MaskDecoder(
            config.hidden_dim,
            config.mask_dim,
            config.num_heads,
            config.ffn_dim,
            config.num_layers,
            config.num_queries,
            class_head,
            config.frame_embedding,
            config.max_frames,
        )
        self.stem = PixelStem(config.stem_channels, config.mask_dim) if config.stem_channels else None
        self.image_features = None
        if config.image_backbone:
            self.image_features = ImageFeatureBranch(
                config.hidden_dim, config.mask_dim, config.image_backbone
            )
        self.dense_aux = None
        if config.dense_aux:
            self.dense_aux = DenseAuxHead(config.mask_dim, config.text_dim, config.dense_embed_dim)

    def features(
        self, enc_features: torch.Tensor, dec_features: torch.Tensor, images: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """-> bridge tokens G (B, N, h, w, D) and mask features M (B, N, 4h, 4w, mask_dim)."""
        skips = token_addition = None
        if self.stem is None and self.image_features is None:
            return self.bridge(enc_features, dec_features)
        if images is None:
            raise ValueError("this head reads the images (pixel stem / image features): pass (B, N, 3, H, W)")
        h, w = enc_features.shape[2:4]
        sizes = self.bridge.upscaler.stage_sizes(h, w)
        if self.stem is not None:
            skips = self.stem(images, sizes)
        if self.image_features is not None:
            token_addition, image_skips = self.image_features(images, (h, w), sizes)
            skips = image_skips if skips is None else [a + b for a, b in zip(skips, image_skips)]
        return self.bridge(enc_features, dec_features, skips, token_addition)

    def dense_outputs(self, mask_features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """M (B, N, h4, w4, mask_dim) -> per-pixel class logits (B, N, h4, w4, C), instance
        embeddings (B, N, h4, w4, dense_embed_dim), log depth (B, N, h4, w4). Needs `config.dense_aux`."""
        if self.dense_aux is None:
            raise ValueError("this head has no dense read-outs (head config dense_aux is off)")
        return self.dense_aux(mask_features, self.decoder.class_head.class_embeddings)

    def forward(
        self,
        enc_features: torch.Tensor,
        dec_features: torch.Tensor,
        queries: torch.Tensor | None = None,
        keep_aux: bool | None = None,
        images: torch.Tensor | None = None,
    ) -> SegmentationOutput:
        tokens, mask_features = self.features(enc_features, dec_features, images)
        out = self.decoder(tokens, mask_features, queries, keep_aux)
        if self.dense_aux is not None and self.training:
            dense = self.dense_outputs(mask_features)
            out.dense_class_logits, out.dense_embeddings, out.dense_log_depth = dense
        return out
