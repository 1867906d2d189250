"""Which frozen features know the classes? The same small per-pixel probe on each feature set.

    python training/probe_features.py imagenet --train data/synth_pool_v2 --heldout data/synth_heldout_192
    python training/probe_features.py random   ...   (the same CNN with random weights)
    python training/probe_features.py encoder --model training/synth_v2/phase_a ...

Features (frozen, computed once):
- `imagenet` / `random`: EfficientNet-Lite0 (`pano3d.layers.efficientnet_lite`) with ImageNet or
  random weights; its stride-8, 16 and 32 maps concatenated at stride 8 (472 channels);
- `encoder`: the patch tokens of a Pano3D model's online encoder (stride 16), frames cropped to a
  multiple of 16.
Probe: 1x1 conv 128 -> GELU -> 3x3 conv 128 -> GELU -> 1x1 conv to the classes, logits upsampled
bilinearly to the frame, cross-entropy; AdamW 1e-3, batch 16 frames, `--steps` steps, seed 0, on
4 frames of each of the first `--train-scenes` scenes of the pool. Scores: 2D mIoU over the classes
present and pixel accuracy, on 40 training scenes and on every frame of the held-out scenes.
`--target depth` trains the same probe to a log depth instead (scale-invariant loss, Eigen et al.
2014) and scores the per-view median-scaled AbsRel. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pano3d.data.reader import SceneFolder, list_scene_folders
from pano3d.layers.efficientnet_lite import EfficientNetLite0, imagenet_lite0_state_dict
from pano3d.model import Pano3D


def read_frames(
    root: Path, scenes: int | None, per_scene: int | None, target: str = "classes"
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """[(images (n, 3, H, W), semantic (n, H, W) or depth (n, H, W))] per scene; `per_scene`
    evenly spaced frames."""
    out = []
    for folder in list_scene_folders(root)[:scenes]:
        scene = SceneFolder(folder)
        ids = scene.frame_ids
        if per_scene:
            ids = ids[:: max(1, len(ids) // per_scene)][:per_scene]
        sample = scene.read(ids)
        label = sample["semantic"].long() if target == "classes" else sample["depth"].float()
        out.append((sample["images"].float(), label))
    return out


def cnn_features(pretrained: bool) -> Callable[[torch.Tensor], torch.Tensor]:
    net = EfficientNetLite0((8, 16, 32)).eval()
    if pretrained:
        net.load_state_dict(imagenet_lite0_state_dict())

    def features(images: torch.Tensor) -> torch.Tensor:
        maps = net(images)
        size = maps[8].shape[-2:]
        resized = [F.interpolate(maps[s], size=size, mode="bilinear", align_corners=False) for s in (16, 32)]
        return torch.cat([maps[8], *resized], 1)

    return features


def encoder_features(model_path: str) -> Callable[[torch.Tensor], torch.Tensor]:
    model = Pano3D.from_pretrained(model_path).eval()

    def features(images: torch.Tensor) -> torch.Tensor:
        H, W = images.shape[-2:]
        encoded = model.backbone.encode(images[None, ..., : H // 16 * 16, : W // 16 * 16])
        h, w = encoded.grid
        tokens = encoded.tokens[0]
        return tokens.reshape(tokens.shape[0], h, w, -1).permute(0, 3, 1, 2)

    return features


def miou(head: nn.Module, data, num_classes: int) -> tuple[float, float]:
    confusion = np.zeros((num_classes, num_classes), np.int64)
    with torch.no_grad():
        for x, y in data:
            logits = F.interpolate(head(x), size=y.shape[-2:], mode="bilinear", align_corners=False)
            predicted, valid = logits.argmax(1), y >= 0
            pairs = (y[valid] * num_classes + predicted[valid]).numpy()
            confusion += np.bincount(pairs, minlength=num_classes**2).reshape(num_classes, num_classes)
    present = confusion.sum(1) > 0
    union = confusion.sum(0) + confusion.sum(1) - np.diag(confusion)
    iou = np.diag(confusion) / np.maximum(union, 1)
    return float(iou[present].mean()), float(np.diag(confusion).sum() / confusion.sum())


def silog_loss(log_depth: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Scale-invariant log-depth loss over the valid (depth > 0) pixels."""
    valid = depth > 0
    diff = log_depth[valid] - depth[valid].log()
    return (diff.square().mean() - 0.85 * diff.mean().square()).clamp_min(0).sqrt()


def depth_abs_rel(head: nn.Module, data) -> float:
    """Mean over views of AbsRel after per-view median scaling."""
    errors = []
    with torch.no_grad():
        for x, y in data:
            pred = F.interpolate(head(x), size=y.shape[-2:], mode="bilinear", align_corners=False)[:, 0].exp()
            for p, g in zip(pred, y):
                valid = g > 0
                p, g = p[valid], g[valid]
                p = p * g.median() / p.median()
                errors.append(float(((p - g).abs() / g).mean()))
    return float(np.mean(errors))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("features", choices=["imagenet", "random", "encoder"])
    parser.add_argument("--model", default="training/synth_v2/phase_a", help="for `encoder`")
    parser.add_argument("--train", type=Path, default=Path("data/synth_pool_v2"))
    parser.add_argument("--heldout", type=Path, default=Path("data/synth_heldout_192"))
    parser.add_argument("--train-scenes", type=int, default=300)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--num-classes", type=int, default=18)
    parser.add_argument("--target", choices=["classes", "depth"], default="classes")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    start = time.time()
    if args.features == "encoder":
        features = encoder_features(args.model)
    else:
        features = cnn_features(args.features == "imagenet")
    with torch.no_grad():
        train = [(features(x), y) for x, y in read_frames(args.train, args.train_scenes, 4, args.target)]
        heldout = [(features(x), y) for x, y in read_frames(args.heldout, None, None, args.target)]
    dims = train[0][0].shape[1]
    inputs, labels = torch.cat([f for f, _ in train]), torch.cat([y for _, y in train])
    head = nn.Sequential(
        nn.Conv2d(dims, 128, 1), nn.GELU(), nn.Conv2d(128, 128, 3, padding=1), nn.GELU(),
        nn.Conv2d(128, args.num_classes if args.target == "classes" else 1, 1),
    )  # fmt: skip
    optimizer = torch.optim.AdamW(head.parameters(), 1e-3, weight_decay=0.01)
    generator = torch.Generator().manual_seed(0)
    for _ in range(args.steps):
        pick = torch.randint(len(inputs), (16,), generator=generator)
        x, y = inputs[pick], labels[pick]
        logits = F.interpolate(head(x), size=y.shape[-2:], mode="bilinear", align_corners=False)
        if args.target == "classes":
            loss = F.cross_entropy(logits, y, ignore_index=-1)
        else:
            loss = silog_loss(logits[:, 0], y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    result = {
        "features": args.features,
        "model": args.model if args.features == "encoder" else None,
        "channels": int(dims),
        "train_scenes": args.train_scenes,
        "steps": args.steps,
        "target": args.target,
        "seconds": round(time.time() - start),
    }
    if args.target == "classes":
        result["train_miou_pixel_accuracy"] = miou(head, train[:40], args.num_classes)
        result["heldout_miou_pixel_accuracy"] = miou(head, heldout, args.num_classes)
    else:
        result["train_depth_abs_rel"] = depth_abs_rel(head, train[:40])
        result["heldout_depth_abs_rel"] = depth_abs_rel(head, heldout)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
