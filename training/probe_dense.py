"""Gate between training phases: what the dense read-outs of a checkpoint know, on held-out scenes.

    python training/probe_dense.py runs/synth_v2_phase_a --data data/synth_heldout_192 [--checkpoint DIR]

Runs the model of a training checkpoint (the run's own config) on every frame of the held-out
scenes (encoder only, or the whole online backbone when the run trained the decoder) and scores
the per-pixel read-outs of the mask features (`HeadConfig.dense_aux`):
- 2D mIoU of the per-pixel class argmax (classes present in the ground truth, IoU over all frames);
- per-view depth AbsRel and delta < 1.25 of the dense log depth after median scaling;
- geometry AbsRel of the pointmap head's depth (z of the local points), when the decoder ran.
Writes the numbers as JSON to stdout (and to --out).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import safetensors.torch
import torch

from pano3d.config import load_config
from pano3d.data.reader import SceneFolder, list_scene_folders
from pano3d.train.checkpoint import latest_checkpoint
from pano3d.train.config import TrainConfig
from pano3d.train.tasks import build_task


def median_scaled_abs_rel(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Per view (H, W): AbsRel and delta < 1.25 after scaling pred by median(gt) / median(pred)."""
    valid = np.isfinite(gt) & (gt > 0) & np.isfinite(pred) & (pred > 0)
    if not valid.any():
        return float("nan"), float("nan")
    p, g = pred[valid], gt[valid]
    p = p * np.median(g) / np.median(p)
    ratio = np.maximum(p / g, g / p)
    return float(np.mean(np.abs(p - g) / g)), float(np.mean(ratio < 1.25))


def probe(run_dir: Path, data: Path, checkpoint: Path | None, frames_per_batch: int = 4) -> dict:
    cfg = load_config(TrainConfig, run_dir / "config.yaml")
    task = build_task(cfg.task)
    wrapper = task.build_model()
    checkpoint = checkpoint or latest_checkpoint(run_dir)
    if checkpoint is None:
        raise SystemExit(f"{run_dir} has no checkpoint yet")
    safetensors.torch.load_model(wrapper, str(checkpoint / "model.safetensors"))
    wrapper.eval()
    model = wrapper.model
    encoder_only = getattr(wrapper, "encoder_only", False)
    num_classes = model.config.head.num_classes
    confusion = np.zeros((num_classes, num_classes), dtype=np.int64)
    dense_rel, dense_delta, geo_rel = [], [], []
    for folder in list_scene_folders(data):
        scene = SceneFolder(folder)
        for start in range(0, len(scene.frame_ids), frames_per_batch):
            sample = scene.read(scene.frame_ids[start : start + frames_per_batch])
            images = sample["images"][None]
            with torch.no_grad():
                if encoder_only:
                    _, dense = wrapper._dense_forward(images)
                    geometry = None
                else:
                    geometry = model.backbone.update(model.backbone.encode(images))[1]
                    _, mask_features = model.head.features(
                        geometry.enc_features, geometry.dec_features, images
                    )
                    dense = model.head.dense_outputs(mask_features)
            logits, _, log_depth = dense
            H, W = sample["depth"].shape[-2:]
            logits = torch.nn.functional.interpolate(
                logits[0].permute(0, 3, 1, 2), size=(H, W), mode="bilinear", align_corners=False
            )
            predicted = logits.argmax(1).numpy()
            truth = sample["semantic"].numpy()
            valid = truth >= 0
            confusion += np.bincount(
                truth[valid] * num_classes + predicted[valid], minlength=num_classes**2
            ).reshape(num_classes, num_classes)
            depth_pred = torch.nn.functional.interpolate(
                log_depth[0][:, None], size=(H, W), mode="bilinear", align_corners=False
            )[:, 0].exp().numpy()
            for view in range(len(depth_pred)):
                rel, delta = median_scaled_abs_rel(depth_pred[view], sample["depth"][view].numpy())
                dense_rel.append(rel)
                dense_delta.append(delta)
                if geometry is not None:
                    z = geometry.local_points[0, view, ..., 2].numpy()
                    geo_rel.append(median_scaled_abs_rel(z, sample["depth"][view].numpy())[0])
    present = confusion.sum(1) > 0
    union = confusion.sum(0) + confusion.sum(1) - np.diag(confusion)
    iou = np.where(union > 0, np.diag(confusion) / np.maximum(union, 1), np.nan)
    names = model.class_names
    return {
        "checkpoint": str(checkpoint),
        "scenes": len(list_scene_folders(data)),
        "dense_miou": float(np.nanmean(iou[present])),
        "dense_pixel_accuracy": float(np.diag(confusion).sum() / max(1, confusion.sum())),
        "dense_iou_per_class": {names[i]: round(float(iou[i]), 4) for i in range(num_classes) if present[i]},
        "dense_depth_abs_rel": float(np.nanmean(dense_rel)),
        "dense_depth_delta_1.25": float(np.nanmean(dense_delta)),
        "geometry_depth_abs_rel": float(np.nanmean(geo_rel)) if geo_rel else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--data", type=Path, required=True, help="held-out scenes (pano3d synth)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the newest")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    result = probe(args.run_dir, args.data, args.checkpoint)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
