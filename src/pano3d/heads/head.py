"""The Pano3D segmentation head: feature bridge + upscaler + mask decoder + class head."""

from __future__ import annotations

import torch
from torch import nn

from pano3d.heads.bridge import FeatureBridge
from pano3d.heads.class_head import DenseClassHead, TextClassHead
from pano3d.heads.config import HeadConfig
from pano3d.heads.mask_decoder import MaskDecoder, SegmentationOutput


class Pano3DHead(nn.Module):
    """E (B, N, h, w, enc_dim), F (B, N, h, w, dec_dim) [, queries (B, K, D)] -> SegmentationOutput."""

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

    def forward(
        self,
        enc_features: torch.Tensor,
        dec_features: torch.Tensor,
        queries: torch.Tensor | None = None,
        keep_aux: bool | None = None,
    ) -> SegmentationOutput:
        tokens, mask_features = self.bridge(enc_features, dec_features)
        return self.decoder(tokens, mask_features, queries, keep_aux)
