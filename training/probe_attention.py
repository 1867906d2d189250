"""Does the geometry decoder attend by correspondence? Its memory cross-attention on held-out pairs.

    python training/probe_attention.py --scenes HELDOUT --model training/synth_v2/phase_b --model RUN_EXPORT

Every frame j of each scene is decoded together with the scene's frame 0 (one update pass of two
views, what training and `pano3d predict` run): view j's tokens cross-attend to view 0's. Per
decoder layer, the head-averaged attention of each of view j's cells over view 0's cells is read
around its GT match: the cells within one cell of where the GT depth and poses move view j's cell
(the rule of `training/probe_pose.py`). Cells that land outside view 0
are left out. Reported per model and layer, by the GT rotation between the two frames: the mean
share of a cell's attention on the (up to 3 x 3) cells around its GT match (attention spread
evenly would put 9 / 108 = 8 % there on the 12 x 9 grid). Compare with the probe of the
frozen features (`probe_pose.py`): if the features match and the attention does not, the decoder
has not learned to attend by them. `--model cnn` scores, instead of a decoder, the attention a
correspondence bias would give: softmax(cos / 0.05) of the frozen ImageNet EfficientNet-Lite0's
stride-8/16/32 maps on the patch grid (`pano3d.backbones.image_tokens` without its projection).
Prints one JSON line per model.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from pano3d.data.reader import SceneFiles, list_scene_folders
from pano3d.eval.cameras import rotation_angle_deg
from pano3d.model import Pano3D

sys.path.insert(0, str(Path(__file__).parent))
from probe_pose import BINS, cell_points, project_cells  # noqa: E402


def attention_maps(model: Pano3D, images: torch.Tensor) -> list[torch.Tensor]:
    """images (1, 2, 3, H, W) -> per layer (T, T) attention of view 1's cells over view 0's."""
    captured: list[torch.Tensor] = []

    def hook(module, args):
        query, key, _, mask = args
        B, Nq, D = query.shape
        h = module.num_heads
        q = module.projq(query).reshape(B, Nq, h, D // h).transpose(1, 2)
        k = key.reshape(B, key.shape[1], h, D // h).transpose(1, 2).to(q.dtype)
        logits = q @ k.transpose(-1, -2) / (D // h) ** 0.5
        if mask is not None and mask.dtype == torch.bool:
            logits = logits.masked_fill(~mask, float("-inf"))
        elif mask is not None:  # the correspondence bias: beta * cos, -inf where blocked
            logits = logits + mask
        captured.append(logits.softmax(-1).mean(1)[0])

    blocks = model.backbone.decoder.blocks_dec
    handles = [block.cross_attn.register_forward_pre_hook(hook) for block in blocks]
    try:
        with torch.no_grad():
            model.update(images)
    finally:
        for handle in handles:
            handle.remove()
    T = captured[0].shape[0] // 2
    return [a[T:, :T] for a in captured]


class CnnAttention:
    """Stands in for a model: the softmax of the frozen CNN's cosine similarities as 'attention'."""

    patch_size = 16

    def __init__(self, temperature: float = 0.05) -> None:
        from pano3d.backbones.image_tokens import ImageTokens

        self.tokens = ImageTokens(1)
        self.tokens.load_imagenet()
        self.tokens.eval()
        self.temperature = temperature

    def maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        H, W = images.shape[-2:]
        with torch.no_grad():
            _, f = self.tokens(images[0], (H // 16, W // 16), descriptors=True)  # unit-norm cells
        return [(f[1] @ f[0].T / self.temperature).softmax(-1)]


def probe(model, roots: list[Path]) -> dict:
    rows: list[tuple[float, list[float]]] = []
    patch = model.patch_size
    for folder in roots:
        files = SceneFiles(folder)
        frames = files.frames
        reads = [files.read(f, ("rgb", "depth", "intrinsics", "pose")) for f in frames]
        H, W = reads[0]["rgb"].shape[:2]
        grid = (H // patch, W // patch)
        ref = reads[0]
        for j in range(1, len(reads)):
            rj = reads[j]
            pair = np.stack([ref["rgb"], rj["rgb"]])[:, : grid[0] * patch, : grid[1] * patch]
            images = torch.from_numpy(pair.copy()).permute(0, 3, 1, 2).float()[None] / 255
            rel = np.linalg.inv(ref["pose"]) @ rj["pose"]  # camera j -> camera 0
            pj = cell_points(rj["depth"], rj["intrinsics"], grid)
            landing = project_cells(
                pj @ rel[:3, :3].T + rel[:3, 3], ref["intrinsics"], ref["depth"].shape, grid
            )
            seen = landing >= 0
            if seen.sum() < 5:
                continue
            w = grid[1]
            correct = []
            rows_, cols_ = np.divmod(np.arange(grid[0] * w), w)
            near = (np.abs(rows_[None, :] - (landing // w)[:, None]) <= 1) & (
                np.abs(cols_[None, :] - (landing % w)[:, None]) <= 1
            )  # (T_j, T_0): view 0's cells within one cell of where view j's cell lands
            maps = model.maps(images) if isinstance(model, CnnAttention) else attention_maps(model, images)
            for attention in maps:
                mass = (attention.numpy() * near).sum(1)
                correct.append(float(mass[seen].mean()))
            rows.append((float(rotation_angle_deg(rel[:3, :3])), correct))
    out = {}
    for lo, hi in BINS:
        sel = [c for r, c in rows if lo <= r < hi]
        if sel:
            out[f"{lo}-{hi}"] = {
                "pairs": len(sel),
                "correct_per_layer": np.round(np.mean(sel, 0) * 100, 1).tolist(),
            }
    out["all"] = {
        "pairs": len(rows),
        "correct_per_layer": np.round(np.mean([c for _, c in rows], 0) * 100, 1).tolist(),
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", required=True)
    parser.add_argument("--model", action="append", required=True)
    parser.add_argument("--max-scenes", type=int, default=None)
    args = parser.parse_args()
    roots = list_scene_folders(Path(args.scenes))[: args.max_scenes]
    for name in args.model:
        model = CnnAttention() if name == "cnn" else Pano3D.from_pretrained(name).float().eval()
        print(json.dumps({"model": name, **probe(model, roots)}), flush=True)


if __name__ == "__main__":
    main()
