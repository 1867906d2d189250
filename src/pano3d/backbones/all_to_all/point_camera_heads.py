"""Output heads of the all-to-all backbone (Pi3 layout and key names).

- `HeadDecoder` (Pi3 `TransformerDecoder`): `projects` Linear, frame-wise RoPE blocks without
  LayerScale or qk-norm, `linear_out`.
- `LinearPts3d`: one Linear per patch token to `out_dim * p * p` values, then `pixel_shuffle(p)`.
- `CameraHead`: two residual MLP blocks per token, mean over the patches, a 2-layer MLP, then a
  translation (3) and a 9-value rotation made orthonormal by SVD; returns camera-to-world 4x4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pano3d.layers.precision import float_stream
from pano3d.layers.rope2d_positions import PositionsRoPE2D, RoPE2DPositions
from pano3d.layers.transformer_block import TransformerBlock, run_block


class HeadDecoder(nn.Module):
    """tokens (B', T, in_dim), pos (B', T, 2) or RoPE2DPositions -> (B', T, out_dim), frame-wise attention."""

    def __init__(
        self,
        in_dim: int,
        embed_dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float,
        out_dim: int,
        rope: PositionsRoPE2D,
    ) -> None:
        super().__init__()
        self.projects = nn.Linear(in_dim, embed_dim)
        self.blocks = nn.ModuleList(
            TransformerBlock(embed_dim, num_heads, mlp_ratio, rope=rope) for _ in range(depth)
        )
        self.linear_out = nn.Linear(embed_dim, out_dim)
        self.gradient_checkpointing = False

    def forward(self, tokens: torch.Tensor, pos: torch.Tensor | RoPE2DPositions) -> torch.Tensor:
        hidden = self.projects(tokens)
        hidden = float_stream(hidden)  # float32 residual stream under autocast; the matmuls stay bf16
        checkpointed = self.gradient_checkpointing and self.training
        for block in self.blocks:
            hidden = run_block(block, hidden, pos, checkpointed)
        return self.linear_out(hidden)


class LinearPts3d(nn.Module):
    """patch tokens (B', h*w, D) -> per-pixel values (B', h*p, w*p, out_dim)."""

    def __init__(self, patch_size: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Linear(in_dim, out_dim * patch_size**2)

    def forward(self, tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        grid_h, grid_w = grid
        per_patch = self.proj(tokens).transpose(-1, -2).reshape(tokens.shape[0], -1, grid_h, grid_w)
        return F.pixel_shuffle(per_patch, self.patch_size).permute(0, 2, 3, 1)


def svd_orthogonalize(matrices: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) arbitrary -> (..., 3, 3) nearest rotation (det +1) after L2-normalising the rows.

    Computed in fp32 at least (SVD has no half-precision kernels); returned in the input dtype.
    """
    rows_normalised = F.normalize(matrices.float(), p=2, dim=-1)
    u, _, vh = torch.linalg.svd(rows_normalised.transpose(-1, -2))
    v = vh.transpose(-1, -2)
    u_t = u.transpose(-1, -2)
    reflection = torch.linalg.det(v @ u_t)
    v = torch.cat((v[..., :2], v[..., 2:] * reflection[..., None, None]), dim=-1)
    return (v @ u_t).to(matrices.dtype)


class ResidualMlpBlock(nn.Module):
    """x (..., D) -> x + relu(l3(relu(l2(relu(l1(x)))))) (Pi3 `ResConvBlock`, 1x1 convs as Linears)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.res_conv1 = nn.Linear(dim, dim)
        self.res_conv2 = nn.Linear(dim, dim)
        self.res_conv3 = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.res_conv1(x))
        out = F.relu(self.res_conv2(out))
        return x + F.relu(self.res_conv3(out))


class CameraHead(nn.Module):
    """patch tokens (B', h*w, D) -> camera-to-world poses (B', 4, 4) (OpenCV axes)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.res_conv = nn.ModuleList(ResidualMlpBlock(dim) for _ in range(2))
        self.more_mlps = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim), nn.ReLU())
        self.fc_t = nn.Linear(dim, 3)
        self.fc_rot = nn.Linear(dim, 9)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        feat = tokens
        for block in self.res_conv:
            feat = block(feat)
        feat = self.more_mlps(feat.mean(dim=1))
        translation = self.fc_t(feat)
        rotation = svd_orthogonalize(self.fc_rot(feat).reshape(-1, 3, 3))
        top = torch.cat((rotation, translation[:, :, None]), dim=-1)
        bottom = torch.zeros_like(top[:, :1])
        bottom[..., 3] = 1.0
        return torch.cat((top, bottom), dim=1)
