"""The PanSt3R model: MUSt3R backbone + DINOv2 branch + panoptic decoder + stored class embeddings.

    model = PanSt3R(panst3r_preset("v1"))                  # or load_panst3r("folder/")
    out = model.predict(images, num_keyframes=4)            # images[i] (3, H_i, W_i) in [-1, 1]
    out.raw[i] (H_i, W_i, 7), out.pred_logits (Q, C), out.native_masks()[i] (Q, H_i/2, W_i/2)

State dict: `backbone.encoder.*` / `backbone.decoder.*` (official `must3r_encoder.*` /
`must3r_decoder.*`), `dino_encoder.dinov2.*` (HF `Dinov2Model`, 4.x spelling),
`panoptic_decoder.*` (official names), `class_embeddings` (C, lang_dim): the L2-normalised text
embeddings of `config.class_names`.

`predict` replays the official `forward_inference_multi_ar` (see `pano3d.panst3r.inference`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pano3d.backbones.online.model import OnlineBackbone
from pano3d.panst3r.config import PanSt3RConfig
from pano3d.panst3r.decoder import PanopticDecoder
from pano3d.panst3r.dinov2 import DinoBranch
from pano3d.panst3r.inference import predict_multi_view
from pano3d.panst3r.mask_transformer import sine_position_embedding

ARCHITECTURE = "panst3r"


class PanSt3R(nn.Module):
    def __init__(self, config: PanSt3RConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        self.backbone = OnlineBackbone(config.backbone)
        self.dino_encoder = DinoBranch(config.dinov2, output_stride=config.backbone.patch_size)
        self.panoptic_decoder = PanopticDecoder(config.in_dim, config.decoder)
        self.register_buffer(
            "class_embeddings", torch.zeros(len(config.class_names), config.decoder.lang_dim)
        )

    @property
    def official_portrait(self) -> bool:
        return self.config.portrait == "official"

    def view_features(
        self,
        enc_tokens: torch.Tensor,
        pos: torch.Tensor,
        dec_tokens: torch.Tensor,
        image: torch.Tensor,
        trace: dict | None = None,
        key: str = "",
        with_memory: bool = True,
    ) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor, bool]:
        """One view: enc_tokens (T, D_enc), pos (T, 2), dec_tokens (T, D_dec) (last decoder layer
        after norm_dec), image (3, H, W) in [-1, 1] ->
        (memory (1, hidden, a, b), its position embedding (a*b, hidden), mask features
        (1, mask_dim, c, d), whether the mask features are transposed (official portrait v1)).
        with_memory False (and no trace): memory None, for views that only get the prediction heads."""
        H, W = image.shape[-2:]
        p = self.config.backbone.patch_size
        h, w = H // p, W // p
        official = self.official_portrait
        dino = self.dino_encoder(image[None], native_order=not official)
        tokens = torch.cat((enc_tokens[None], dec_tokens[None], dino), dim=-1)
        memory, mask_features = self.panoptic_decoder.view_features(
            tokens, pos[None], image[None], (h, w), with_memory or trace is not None
        )
        # official: the position embedding of the native grid is used whatever the layout of the tokens
        memory_pos = sine_position_embedding(h, w, self.config.decoder.hidden_dim // 2, device=image.device)
        transposed = False
        if official and H > W:
            memory = None if memory is None else memory.transpose(-1, -2)
            if self.config.decoder.upscaler.kind == "pixel_shuffle":
                mask_features = mask_features.transpose(-1, -2)
                transposed = True
        if trace is not None:
            trace[f"dino/{key}"] = dino[0]
            trace[f"memory/{key}"] = memory[0]
            trace[f"mask_features/{key}"] = mask_features[0]
        return memory, memory_pos, mask_features, transposed

    def predict(
        self,
        images: Sequence[torch.Tensor],
        num_keyframes: int | None = None,
        class_embeddings: torch.Tensor | None = None,
        trace: dict | None = None,
    ):
        """images[i] (3, H_i, W_i) in [-1, 1] -> `PanSt3ROutput` (see its docstring).

        num_keyframes: default `config.num_keyframes`; class_embeddings (C, lang_dim), default the
        stored ones; trace: optional dict filled with intermediates (parity tests)."""
        embeddings = self.class_embeddings if class_embeddings is None else class_embeddings
        return predict_multi_view(self, images, num_keyframes or self.config.num_keyframes, embeddings, trace)
