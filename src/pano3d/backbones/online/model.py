"""The online memory backbone (MUSt3R architecture): encoder + memory decoder + pointmap head.

    backbone = OnlineBackbone(online_preset("small"))       # or load_online_backbone("model/")
    enc = backbone.encode(images)                           # images (B, N, 3, H, W) in [0, 1]
    memory, geo = backbone.update(enc)                      # initialise the memory with N views
    memory, geo2 = backbone.update(more_enc, memory)        # add views
    geo3 = backbone.render(query_enc, memory)               # predict views without storing them
    geo.points, geo.local_points, geo.conf, geo.dec_features, ...

`decode` is the low-level call with the official signature (tokens / lists of per-aspect-ratio
tokens, `true_shape`, optional memory, `render`, `return_feats`), used by the parity tests and
the offline sequence.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from pano3d.backbones.base import EncoderOutput, GeometryOutput
from pano3d.backbones.image_tokens import ImageTokens
from pano3d.backbones.io import load_backbone_folder, load_state_strict, save_backbone_folder
from pano3d.backbones.online.config import OnlineBackboneConfig
from pano3d.backbones.online.decoder import DecoderGroup, DecoderOutput, MemoryDecoder
from pano3d.backbones.online.encoder import CroCoEncoder
from pano3d.backbones.online.memory import Memory
from pano3d.backbones.online.pointmap_head import postprocess_raw
from pano3d.config import from_dict
from pano3d.geometry.cameras import camera_poses_from_pointmaps
from pano3d.layers.rope2d import RoPE2D
from pano3d.runtime.streams import in_frame_streams

ARCHITECTURE = "must3r"


class OnlineBackbone(nn.Module):
    """State dict: `encoder.<official encoder key>`, `decoder.<official decoder key>`."""

    def __init__(self, config: OnlineBackboneConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        self.encoder = CroCoEncoder(
            config.patch_size,
            config.enc_embed_dim,
            config.enc_depth,
            config.enc_num_heads,
            config.mlp_ratio,
            RoPE2D(config.rope_base, config.rope_f0),
        )
        self.decoder = MemoryDecoder(
            config.enc_embed_dim,
            config.dec_embed_dim,
            config.dec_depth,
            config.dec_num_heads,
            config.mlp_ratio,
            config.patch_size,
            RoPE2D(config.rope_base, config.rope_f0),
            feedback=config.feedback,
            memory_mode=config.memory_mode,
            correspondence_bias=config.correspondence_bias,
        )
        # hybrid encoder tokens (off by default; pano3d.backbones.image_tokens says why)
        self.image_tokens = ImageTokens(config.enc_embed_dim) if config.image_tokens else None

    @property
    def patch_size(self) -> int:
        return self.config.patch_size

    def freeze_encoder(self, frozen: bool = True) -> OnlineBackbone:
        """Stop (or restore) gradients to the encoder weights (Pano3D trains with it frozen)."""
        for p in self.encoder.parameters():
            p.requires_grad_(not frozen)
        return self

    # ---------------------------------------------------------------- encoder
    def encode(self, images: torch.Tensor) -> EncoderOutput:
        """images (B, N, 3, H, W) in [0, 1] -> EncoderOutput (the [-1, 1] normalisation happens here)."""
        return self.encode_normalized(images * 2.0 - 1.0)

    def encode_normalized(self, images: torch.Tensor) -> EncoderOutput:
        """images (B, N, 3, H, W) already normalised to [-1, 1] (DUSt3R ImgNorm) -> EncoderOutput."""
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be (B, N, 3, H, W), got {tuple(images.shape)}")
        B, N, _, H, W = images.shape
        flat = images.reshape(B * N, 3, H, W)
        tokens, pos = in_frame_streams(self.encoder, flat)
        p = self.patch_size
        descriptors = None
        if self.image_tokens is not None:
            grid = (H // p, W // p)
            if self.config.correspondence_bias:
                added, descriptors = self.image_tokens((flat + 1.0) * 0.5, grid, descriptors=True)
                descriptors = descriptors.reshape(B, N, *descriptors.shape[1:])
            else:
                added = self.image_tokens((flat + 1.0) * 0.5, grid)
            tokens = tokens + added.to(tokens.dtype)
        return EncoderOutput(
            tokens=tokens.reshape(B, N, *tokens.shape[1:]),
            pos=pos.reshape(B, N, *pos.shape[1:]),
            grid=(H // p, W // p),
            image_size=(H, W),
            descriptors=descriptors,
        )

    # ---------------------------------------------------------------- decoder, clean API
    def update(
        self, enc: EncoderOutput, memory: Memory | None = None, compute_cameras: bool = False
    ) -> tuple[Memory, GeometryOutput]:
        """Add the views of `enc` to the memory (a new one when `memory` is None; its first view
        becomes the reference frame) -> (new memory, their geometry). `memory` itself is not modified."""
        out = self.decoder([_group(enc)], memory, render=False)
        return out.memory, self._geometry(out, enc, compute_cameras)

    def render(self, enc: EncoderOutput, memory: Memory, compute_cameras: bool = False) -> GeometryOutput:
        """Predict the views of `enc` from the memory without changing it."""
        out = self.decoder([_group(enc)], memory, render=True)
        return self._geometry(out, enc, compute_cameras)

    def _geometry(self, out: DecoderOutput, enc: EncoderOutput, compute_cameras: bool) -> GeometryOutput:
        raw = out.raw[0]
        pred = postprocess_raw(raw, self.config.pointmap_activation)
        B, N = raw.shape[:2]
        h, w = enc.grid
        poses = (
            camera_poses_from_pointmaps(pred["local_points"], pred["points"], pred["conf"])
            if compute_cameras
            else None
        )
        return GeometryOutput(
            points=pred["points"],
            local_points=pred["local_points"],
            conf=pred["conf"],
            camera_poses=poses,
            enc_features=enc.tokens.reshape(B, N, h, w, -1),
            dec_features=out.features[0][-1].reshape(B, N, h, w, -1),
            raw=raw,
        )

    # ---------------------------------------------------------------- decoder, official-like call
    def decode(
        self,
        x: torch.Tensor | Sequence[torch.Tensor],
        pos: torch.Tensor | Sequence[torch.Tensor],
        true_shape: torch.Tensor | Sequence[torch.Tensor],
        memory: Memory | None = None,
        render: bool = False,
        return_feats: bool = False,
    ):
        """Official `decoder(x, pos, true_shape, mem, render, return_feats)`.

        x (B, n, N, D_enc), pos (B, n, N, 2), true_shape (B, n, 2) (H, W) -- or lists of those,
        one per aspect-ratio group. Returns (memory, raw (B, n, H, W, 7)) or, with return_feats,
        (memory, raw, feats) where feats is the official list [encoder tokens, block 1..L-1
        outputs, last block output after norm_dec], each (B, n, N, D). List input gives lists.
        """
        is_list = isinstance(x, (list, tuple))
        xs, ps, ts = (list(x), list(pos), list(true_shape)) if is_list else ([x], [pos], [true_shape])
        groups = []
        for xi, pi, ti in zip(xs, ps, ts):
            shapes = ti.reshape(-1, 2)
            if not bool((shapes == shapes[0]).all()):
                raise ValueError("all views of one group must share one true_shape; pass a list of groups")
            groups.append(DecoderGroup(xi, pi, (int(shapes[0, 0]), int(shapes[0, 1]))))
        out = self.decoder(groups, memory, render=render, return_all_features=return_feats)
        raw = out.raw if is_list else out.raw[0]
        if not return_feats:
            return out.memory, raw
        return out.memory, raw, out.features if is_list else out.features[0]

    def decode_groups(
        self,
        groups: list[DecoderGroup],
        memory: Memory | None = None,
        render: bool = False,
        replay: bool = False,
    ) -> DecoderOutput:
        """Low-level multi-aspect-ratio call returning the full `DecoderOutput`."""
        return self.decoder(groups, memory, render=render, replay=replay)


def select_views(enc: EncoderOutput, views: slice | Sequence[int]) -> EncoderOutput:
    """The views `views` (a slice or indices along N) of an EncoderOutput."""
    index = views if isinstance(views, slice) else list(views)
    descriptors = enc.descriptors[:, index] if enc.descriptors is not None else None
    return EncoderOutput(enc.tokens[:, index], enc.pos[:, index], enc.grid, enc.image_size, descriptors)


def _group(enc: EncoderOutput) -> DecoderGroup:
    return DecoderGroup(enc.tokens, enc.pos, enc.image_size, enc.descriptors)


def load_online_backbone(path: str | Path, device: str | torch.device = "cpu") -> OnlineBackbone:
    """Build an `OnlineBackbone` from a model folder written by `save_online_backbone` / `pano3d convert`."""
    _, config_dict, state = load_backbone_folder(path, device=device, expected_architecture=ARCHITECTURE)
    config = from_dict(OnlineBackboneConfig, config_dict, prefix="config")
    with torch.device("meta"):
        model = OnlineBackbone(config)
    load_state_strict(model, state, where=f"model folder {path}", assign=True)
    return model.to(device)


def save_online_backbone(model: OnlineBackbone, path: str | Path) -> Path:
    """Write `model` as a model folder (config.json + model.safetensors), atomically."""
    return save_backbone_folder(model, model.config, path, ARCHITECTURE)
