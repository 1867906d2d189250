"""The all-to-all reconstruction backbone (Pi3 architecture).

images (B, N, 3, H, W) in [0, 1] -> `GeometryOutput` with camera-frame pointmaps, world pointmaps
(in the frame of the predicted poses), confidences, camera-to-world poses and the encoder /
decoder feature grids for the Pano3D head. Sub-module and parameter names equal the official
`pi3.models.pi3.Pi3`, so an official state dict loads without renaming.

There is no reference frame: permuting the input frames permutes every output the same way.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import nn

from pano3d.backbones.all_to_all.config import AllToAllBackboneConfig
from pano3d.backbones.all_to_all.decoder import AlternatingDecoder, patch_positions
from pano3d.backbones.all_to_all.dinov2 import DinoV2Encoder
from pano3d.backbones.all_to_all.point_camera_heads import CameraHead, HeadDecoder, LinearPts3d
from pano3d.backbones.base import GeometryOutput
from pano3d.layers.rope2d_positions import PositionsRoPE2D, RoPE2DPositions
from pano3d.runtime.streams import in_frame_streams, run_streams, split_evenly, stream_count

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# exp(80) ~ 5.5e34 is still finite in fp32; larger logits would turn the exposed confidence into inf
MAX_CONF_LOGIT = 80.0


def full_precision(device: torch.device) -> contextlib.AbstractContextManager:
    """Disable autocast on `device` (the official heads always run in fp32)."""
    if torch.amp.is_autocast_available(device.type):
        return torch.autocast(device_type=device.type, enabled=False)
    return contextlib.nullcontext()


@dataclass
class HeadInputs:
    """What the decoder hands to the heads, frames flattened into the batch.

    hidden: (B*N, R + h*w, 2*D_dec) decoder output, R register tokens first.
    pos:    (B*N, R + h*w, 2) RoPE positions (0 for registers, (y+1, x+1) for patches).
    frame_positions: the same positions of one frame with their cached RoPE tables.
    """

    hidden: torch.Tensor
    pos: torch.Tensor
    frame_positions: RoPE2DPositions


class AllToAllBackbone(nn.Module):
    """Pi3-architecture backbone. forward(images (B, N, 3, H, W) in [0, 1]) -> GeometryOutput."""

    def __init__(self, config: AllToAllBackboneConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        c = config
        self.patch_size = c.patch_size
        self.num_registers = c.dec_num_register_tokens
        self.encoder = DinoV2Encoder(
            c.enc_embed_dim,
            c.enc_depth,
            c.enc_num_heads,
            c.enc_mlp_ratio,
            c.patch_size,
            c.pos_embed_grid,
            c.enc_num_register_tokens,
            c.enc_layer_scale_init,
        )
        self.rope = PositionsRoPE2D(base=c.rope_base)
        self.decoder = AlternatingDecoder(
            c.dec_embed_dim, c.dec_depth, c.dec_num_heads, c.dec_mlp_ratio, c.dec_layer_scale_init, self.rope
        )
        self.register_token = nn.Parameter(torch.zeros(1, 1, c.dec_num_register_tokens, c.dec_embed_dim))
        head_args = (2 * c.dec_embed_dim, c.head_embed_dim, c.head_depth, c.head_num_heads, c.head_mlp_ratio)
        self.point_decoder = HeadDecoder(*head_args, c.point_out_dim, self.rope)
        self.point_head = LinearPts3d(c.patch_size, c.point_out_dim, 3)
        self.conf_decoder = HeadDecoder(*head_args, c.point_out_dim, self.rope)
        self.conf_head = LinearPts3d(c.patch_size, c.point_out_dim, 1)
        self.camera_decoder = HeadDecoder(*head_args, c.camera_out_dim, self.rope)
        self.camera_head = CameraHead(c.camera_out_dim)
        self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("image_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Initialisation for training from scratch (as the official code: timm ViT init)."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        nn.init.trunc_normal_(self.encoder.pos_embed, std=0.02)
        nn.init.normal_(self.encoder.cls_token, std=1e-6)
        if self.encoder.register_tokens is not None:
            nn.init.normal_(self.encoder.register_tokens, std=1e-6)
        nn.init.normal_(self.register_token, std=1e-6)

    def set_gradient_checkpointing(self, enabled: bool = True, encoder: bool = True) -> None:
        """Recompute block activations in the backward pass (training only; outputs are unchanged)."""
        self.encoder.gradient_checkpointing = enabled and encoder
        for module in (self.decoder, self.point_decoder, self.conf_decoder, self.camera_decoder):
            module.gradient_checkpointing = enabled

    def grid(self, height: int, width: int) -> tuple[int, int]:
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(
                f"image size {height}x{width} is not a multiple of the patch size {self.patch_size}; "
                "resize or crop the images first"
            )
        return height // self.patch_size, width // self.patch_size

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, N, 3, H, W) in [0, 1] -> encoder patch tokens (B, N, h*w, D_enc)."""
        B, N, _, H, W = images.shape
        normalised = (images - self.image_mean) / self.image_std
        tokens = in_frame_streams(self.encoder, normalised.reshape(B * N, 3, H, W))
        return tokens.reshape(B, N, tokens.shape[1], tokens.shape[2])

    def decode(self, enc_tokens: torch.Tensor, grid: tuple[int, int]) -> HeadInputs:
        """enc_tokens (B, N, h*w, D) -> HeadInputs with (B*N, R + h*w, 2D) hidden and positions."""
        B, N, _, D = enc_tokens.shape
        registers = self.register_token.to(enc_tokens.dtype).expand(B, N, -1, -1)
        tokens = torch.cat((registers, enc_tokens), dim=2)
        frame_pos = patch_positions(grid[0], grid[1], self.num_registers, enc_tokens.device)
        frame_positions = RoPE2DPositions(frame_pos, max_position=max(grid))
        hidden = self.decoder(tokens, frame_positions)
        T = tokens.shape[2]
        return HeadInputs(hidden.reshape(B * N, T, 2 * D), frame_pos.expand(B * N, T, 2), frame_positions)

    def run_heads(self, inputs: HeadInputs, grid: tuple[int, int]) -> dict[str, torch.Tensor]:
        """HeadInputs -> the official outputs for B*N frames (frames flattened):

        local_points (B*N, H, W, 3), conf (B*N, H, W, 1) logits, camera_poses (B*N, 4, 4).
        The head decoders follow the ambient autocast; the final heads run with autocast off, in
        the dtype of their weights (fp32 unless the whole model was cast to a lower precision).
        Frames are independent here, so they may run in frame streams (`pano3d.runtime.streams`).
        """
        frames = inputs.hidden.shape[0]
        streams = stream_count(frames, inputs.hidden.device)
        if streams > 1:
            parts = [
                HeadInputs(inputs.hidden[s], inputs.pos[s], inputs.frame_positions)
                for s in split_evenly(frames, streams)
            ]
            outputs = run_streams(lambda part: self.run_heads(part, grid), parts)
            return {key: torch.cat([out[key] for out in outputs]) for key in outputs[0]}
        r = self.num_registers
        head_dtype = self.point_head.proj.weight.dtype
        point_hidden = self.point_decoder(inputs.hidden, inputs.frame_positions)[:, r:]
        conf_hidden = self.conf_decoder(inputs.hidden, inputs.frame_positions)[:, r:]
        camera_hidden = self.camera_decoder(inputs.hidden, inputs.frame_positions)[:, r:]
        with full_precision(inputs.hidden.device):
            xy, log_z = self.point_head(point_hidden.to(head_dtype), grid).split([2, 1], dim=-1)
            z = torch.exp(log_z)
            local_points = torch.cat((xy * z, z), dim=-1)
            conf = self.conf_head(conf_hidden.to(head_dtype), grid)
            camera_poses = self.camera_head(camera_hidden.to(head_dtype))
        return {"local_points": local_points, "conf": conf, "camera_poses": camera_poses}

    def forward(self, images: torch.Tensor) -> GeometryOutput:
        """images (B, N, 3, H, W) in [0, 1], H and W multiples of 14 -> GeometryOutput.

        raw: dict with the official outputs `points`, `local_points` (B, N, H, W, 3),
             `conf` (B, N, H, W, 1) logits and `camera_poses` (B, N, 4, 4).
        """
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be (B, N, 3, H, W), got {tuple(images.shape)}")
        B, N, _, H, W = images.shape
        grid = self.grid(H, W)
        enc_tokens = self.encode(images)
        head_inputs = self.decode(enc_tokens, grid)
        per_frame = self.run_heads(head_inputs, grid)
        local_points = per_frame["local_points"].reshape(B, N, H, W, 3)
        conf_logits = per_frame["conf"].reshape(B, N, H, W, 1)
        camera_poses = per_frame["camera_poses"].reshape(B, N, 4, 4)
        with full_precision(images.device):
            rotation, translation = camera_poses[:, :, :3, :3], camera_poses[:, :, None, None, :3, 3]
            points = torch.einsum("bnij,bnhwj->bnhwi", rotation, local_points) + translation
        dec_dim = head_inputs.hidden.shape[-1]
        dec_features = head_inputs.hidden[:, self.num_registers :].reshape(B, N, grid[0], grid[1], dec_dim)
        enc_features = enc_tokens.reshape(B, N, grid[0], grid[1], enc_tokens.shape[-1])
        raw = {
            "points": points,
            "local_points": local_points,
            "conf": conf_logits,
            "camera_poses": camera_poses,
        }
        return GeometryOutput(
            points=points,
            local_points=local_points,
            conf=1.0 + torch.exp(conf_logits[..., 0].clamp(max=MAX_CONF_LOGIT)),
            camera_poses=camera_poses,
            enc_features=enc_features,
            dec_features=dec_features,
            raw=raw,
        )
