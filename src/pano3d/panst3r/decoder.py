"""PanSt3R panoptic decoder: input mixer -> upscaler (per view) -> mask transformer (all views).

Per token the input is [MUSt3R encoder | MUSt3R decoder (after norm_dec) | DINOv2] (official
order). v1 has no input mixer; v2's (`InputMixer`) is Linear(in -> hidden) followed by croco ViT
blocks with 2-D RoPE100 on the MUSt3R token positions (LayerNorm eps 1e-5) and a LayerNorm.

State-dict keys equal the official `PanopticDecoder`'s: `input_mixer.{in_proj,mixer_blk.{i},
mixer_norm}.*`, `upscaler.*`, `mask_transformer.*` (no text-encoder keys: class embeddings are
given, see `pano3d.text.panst3r_tower`).
"""

from __future__ import annotations

import torch
from torch import nn

from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.transformer_block import TransformerBlock
from pano3d.panst3r.config import InputMixerConfig, PanopticDecoderConfig
from pano3d.panst3r.loftup import LoftUpUpscaler
from pano3d.panst3r.mask_transformer import MaskTransformer
from pano3d.panst3r.pixel_shuffle import PixelShuffleUpscaler


class InputMixer(nn.Module):
    """tokens (B, T, C_in), pos (B, T, 2) int64 (y, x) -> (B, T, hidden)."""

    def __init__(self, in_dim: int, cfg: InputMixerConfig) -> None:
        super().__init__()
        self.in_proj = nn.Linear(in_dim, cfg.hidden_dim)
        rope = RoPE2D(100.0)
        self.mixer_blk = nn.ModuleList(
            TransformerBlock(
                cfg.hidden_dim, cfg.num_heads, cfg.ff_dim_mult, qkv_bias=True, rope=rope, norm_eps=1e-5
            )
            for _ in range(cfg.num_layers)
        )
        self.mixer_norm = nn.LayerNorm(cfg.hidden_dim)

    def forward(self, tokens: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        x = self.in_proj(tokens)
        for block in self.mixer_blk:
            x = block(x, pos)
        return self.mixer_norm(x)


class PanopticDecoder(nn.Module):
    def __init__(self, in_dim: int, cfg: PanopticDecoderConfig) -> None:
        super().__init__()
        self.config = cfg
        self.input_mixer = InputMixer(in_dim, cfg.input_mixer) if cfg.input_mixer is not None else None
        up = cfg.upscaler
        if up.kind == "pixel_shuffle":
            width = cfg.input_mixer.hidden_dim if cfg.input_mixer is not None else in_dim
            self.upscaler: nn.Module = PixelShuffleUpscaler(width, list(up.fp_dim), up.hidden_dim_factor)
        else:
            self.upscaler = LoftUpUpscaler(
                cfg.hidden_dim, up.dim, up.output_stride, up.n_freqs, up.num_heads, up.num_layers
            )
        self.mask_transformer = MaskTransformer(
            cfg.hidden_dim,
            cfg.ff_dim,
            cfg.mask_dim,
            cfg.num_queries,
            cfg.num_heads,
            cfg.dec_layers,
            cfg.lang_dim,
        )

    def view_features(
        self,
        tokens: torch.Tensor,
        pos: torch.Tensor,
        image: torch.Tensor,
        grid: tuple[int, int],
        with_memory: bool = True,
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """One view group: concatenated tokens (B, h*w, C_in), pos (B, h*w, 2), image (B, 3, H, W)
        in [-1, 1] -> (stride-16 memory (B, hidden, h, w), mask features (B, mask_dim, H/2, W/2)),
        both in the native layout. with_memory False: the memory is not computed (None; views that
        only get the prediction heads do not use it; official: computed and dropped)."""
        if self.input_mixer is not None:
            tokens = self.input_mixer(tokens, pos)
        return self.upscaler(tokens, image, grid, with_memory)
