"""What the MUSt3R memory decoder takes and returns, and the layout of its views.

Views of one call come in groups (one image size each); inside the decoder each group's views are
(B*n_g, N_g, D) tensors, and the cross-attention sees them concatenated into one
(B, sum n_g N_g, D) sequence in group / view / token order (`concat_views`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pano3d.backbones.online.memory import Memory


@dataclass
class DecoderGroup:
    """One group of views sharing an image size.

    tokens: (B, n, N, D_enc) encoder tokens; pos: (B, n, N, 2) int64 (y, x); image_size: (H, W);
    descriptors: only for a decoder with a correspondence bias.
    """

    tokens: torch.Tensor
    pos: torch.Tensor
    image_size: tuple[int, int]
    descriptors: torch.Tensor | None = None  # (B, n, N, D_desc): the correspondence bias's cells


@dataclass
class DecoderOutput:
    """memory: the memory after the call (the input memory for render).
    raw: per group (B, n, H, W, 7) fp32 head output.
    features: per group [encoder tokens (B, n, N, D_enc), ..., final tokens after norm_dec
              (B, n, N, D)]; with `return_all_features` the outputs of every block are in between
              (the official `return_feats` list), otherwise only the two ends.
    new_tokens: update / replay only: the stored form (B, n_total*N, D_mem) per layer of the new
              views (feedback applied), and new_token_views (n_total*N,) the view index (0-based in
              call order) of each of those tokens.
    """

    memory: Memory
    raw: list[torch.Tensor]
    features: list[list[torch.Tensor]]
    new_tokens: list[torch.Tensor] | None = None
    new_token_views: torch.Tensor | None = None


def concat_views(views: list[torch.Tensor], batch_size: int) -> torch.Tensor:
    """[(B*n_g, N_g, D)] -> (B, sum n_g N_g, D) in group / view / token order."""
    flat = [x.reshape(batch_size, -1, x.shape[-1]) for x in views]
    return flat[0] if len(flat) == 1 else torch.cat(flat, dim=1)


def split_views(joint: torch.Tensor, like: list[torch.Tensor], batch_size: int) -> list[torch.Tensor]:
    """The inverse of `concat_views`: (B, sum n_g N_g, D) -> tensors shaped like `like`."""
    sizes = [x.shape[0] // batch_size * x.shape[1] for x in like]
    parts = joint.split(sizes, dim=1) if len(like) > 1 else (joint,)
    return [p.reshape(x.shape) for p, x in zip(parts, like)]
