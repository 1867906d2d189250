"""One overfit run of the online geometry (issue 27 item 3): short training, then camera accuracy.

    python training/overfit.py --train /tmp/data/train10 --train-scenes 1 --seq-frames 4 --stride 5 5 \
        --steps 300 --eval /tmp/data/train10:1 --eval /tmp/data/heldout4 -o runs/overfit/one_seq

Trains from `--init` (default: the recipe-v2 phase-B checkpoint) with `pano3d train`'s Trainer on
the first `--train-scenes` scene folders of `--train`, then reports per evaluation set (`ROOT` or
`ROOT:K` for its first K scenes, `--eval-frames` frames from frame 0 every `--eval-stride`):

* RRA@5/15/30: share of all frame pairs whose relative rotation error is below the threshold
  (`pano3d.eval.cameras.pair_errors`, the camera protocol of `pano3d eval`)
  (the cameras of `pano3d predict`: Weiszfeld focal + robust Procrustes of local onto global
  pointmaps), and the same share for a prediction of identity rotations (what a collapsed model
  scores);
* the consecutive-frame rotations predicted vs GT, per scene.

Two geometry read-outs: `update` (all frames in one memory-update pass, what stage `dense`
trains) and `render` (those frames rendered against that memory, what `pano3d predict` returns).
`--mode dense` trains stage `dense` with the dense losses at 0 (one update pass of all views);
`--mode two_phase K` trains stage `geometry` (K update views, all views rendered, both supervised).
`--steps 0` only evaluates `--init`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pano3d.config import from_dict
from pano3d.data.reader import SceneFolder, list_scene_folders
from pano3d.eval.cameras import THRESHOLDS, pair_errors, rotation_angle_deg
from pano3d.inference.chunks import cameras_from_geometry
from pano3d.losses.config import OnlineGeometryConfig
from pano3d.losses.geometry_online import online_geometry_loss
from pano3d.model import Pano3D
from pano3d.train.config import TrainConfig
from pano3d.train.trainer import Trainer

PHASE_B = "training/synth_v2/phase_b"


def consecutive_rotations(poses: np.ndarray) -> list[float]:
    rel = np.swapaxes(poses[:-1, :3, :3], -1, -2) @ poses[1:, :3, :3]
    return [round(float(a), 1) for a in rotation_angle_deg(rel)]


def eval_scene(backbone, folder: Path, frames: int, stride: int) -> dict:
    scene = SceneFolder(folder)
    ids = scene.frame_ids[::stride][:frames]
    sample = scene.read(ids)
    gt = sample["camera_poses"].double().numpy()
    with torch.no_grad():
        enc = backbone.encode(sample["images"][None])
        memory, update = backbone.update(enc)
        render = backbone.render(enc, memory)
    out = {"scene": folder.name, "frames": ids, "gt_consecutive": consecutive_rotations(gt)}
    identity = pair_errors(gt, np.repeat(np.eye(4)[None], len(gt), axis=0))[0]
    out["identity_rra15"] = float((identity <= 15).mean())
    batch = {k: sample[k][None] for k in ("depth", "intrinsics", "camera_poses")}
    for name, geo in (("update", update), ("render", render)):
        _, poses = cameras_from_geometry(geo.local_points[0], geo.points[0], geo.conf[0])
        poses = poses.double().numpy()
        errors = pair_errors(gt, poses)[0]
        out[name] = {f"rra{t}": float((errors <= t).mean()) for t in THRESHOLDS}
        out[name]["consecutive"] = consecutive_rotations(poses)
        out[name].update(pointmap_errors(geo, batch))
    return out


def pointmap_errors(geo, batch: dict) -> dict:
    """Mean log-norm distance to the GT (the online loss with C = 1, alpha = 0) of the global and
    the local pointmaps, and of the local pointmaps put in place of the global ones (identity poses)."""
    cfg = OnlineGeometryConfig(alpha=0.0)
    ones = torch.ones_like(geo.conf)
    args = (batch["depth"], batch["intrinsics"], batch["camera_poses"])
    own = online_geometry_loss(geo.points, geo.local_points, ones, *args, config=cfg)
    identity = online_geometry_loss(geo.local_points, geo.local_points, ones, *args, config=cfg)
    return {
        "global_error": round(float(own["loss_global"]), 4),
        "local_error": round(float(own["loss_local"]), 4),
        "global_error_if_global_were_local": round(float(identity["loss_global"]), 4),
    }


def evaluate(model_folder: str, specs: list[str], frames: int, stride: int) -> dict:
    backbone = Pano3D.from_pretrained(model_folder).eval().backbone
    results = {}
    for spec in specs:
        root, _, count = spec.partition(":")
        folders = list_scene_folders(root)[: int(count) if count else None]
        scenes = [eval_scene(backbone, f, frames, stride) for f in folders]
        mean = {
            f"{phase}_rra{t}": round(100 * float(np.mean([s[phase][f"rra{t}"] for s in scenes])), 1)
            for phase in ("update", "render")
            for t in THRESHOLDS
        }
        for phase in ("update", "render"):
            for key in ("global_error", "local_error", "global_error_if_global_were_local"):
                mean[f"{phase}_{key}"] = round(float(np.mean([s[phase][key] for s in scenes])), 4)
        mean["identity_rra15"] = round(100 * float(np.mean([s["identity_rra15"] for s in scenes])), 1)
        results[spec] = {"mean_percent": mean, "scenes": scenes}
    return results


def train_config(args: argparse.Namespace) -> TrainConfig:
    stage = "dense" if args.mode == "dense" else "geometry"
    options = {
        "stage": stage,
        "model": "small",
        "init_from": args.init,
        "model_overrides": {"freeze_encoder": False, "head": {"stem_channels": 32, "dense_aux": True}},
        "losses": {
            "lambda_geo": 1.0,
            "dense_aux": {"class_weight": 0.0, "embed_weight": 0.0, "depth_weight": 0.0},
            "two_phase": {"num_update_views": args.update_views},
        },
        "train_data": {"root": args.train, "scenes": args.train_scenes, "frames": 16, "size": [192, 144]},
        "val_data": {"root": args.train, "scenes": 1, "frames": 16, "size": [192, 144]},
        "sampler": {"num_frames": args.seq_frames, "min_stride": args.stride[0],
                    "max_stride": args.stride[1]},  # fmt: skip
        "transform": {
            "size": [192, 144],
            "crop": args.crop,
            "zoom": list(args.zoom),
            "hflip": args.hflip,
            "jitter": None,
        },
        "sequences_per_scene": max(1, args.steps * args.batch // args.train_scenes),
    }
    return from_dict(
        TrainConfig,
        {
            "run_dir": args.output,
            "steps": args.steps,
            "seed": args.seed,
            "device": "cpu",
            "precision": "fp32",
            "threads": args.threads,
            "eval_every": 0,
            "task": {"name": "pano3d", "options": options},
            "optim": {"lr": args.lr, "weight_decay": 0.05, "grad_clip": 1.0},
            "schedule": {"kind": "cosine", "warmup_steps": args.steps // 10, "min_factor": 0.1},
            "data": {"batch_size": args.batch, "num_workers": 0, "shuffle": True},
            "checkpoint": {"every": 0, "keep_last": 1},
            "log": {"every": 20, "tensorboard": False, "progress": False},
        },
    )


def main(argv: list[str] | None = None) -> int:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--init", default=PHASE_B, help="model folder to start from")
    parser.add_argument("--train", help="root of scene folders (pano3d synth, 16 frames at 192x144)")
    parser.add_argument("--train-scenes", type=int, default=1)
    parser.add_argument("--seq-frames", type=int, default=4)
    parser.add_argument("--stride", type=int, nargs=2, default=(1, 1), metavar=("MIN", "MAX"))
    parser.add_argument("--mode", choices=("dense", "two_phase"), default="dense")
    parser.add_argument("--update-views", type=int, default=4, help="update views of --mode two_phase")
    parser.add_argument("--crop", choices=("center", "random"), default="center")
    parser.add_argument("--zoom", type=float, nargs=2, default=(1.0, 1.0))
    parser.add_argument("--hflip", type=float, default=0.0)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eval", action="append", default=[], help="ROOT or ROOT:K scene folders")
    parser.add_argument("--eval-frames", type=int, default=16)
    parser.add_argument("--eval-stride", type=int, default=1)
    parser.add_argument("-o", "--output", required=True, help="run folder (result.json lands here)")
    args = parser.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    model_folder, train_seconds = args.init, 0.0
    if args.steps > 0:
        start = time.time()
        model_folder = str(Trainer(train_config(args)).fit().export_path)
        train_seconds = time.time() - start
    torch.set_num_threads(args.threads)
    start = time.time()
    report = {
        "args": {k: v for k, v in vars(args).items()},
        "train_seconds": round(train_seconds, 1),
        "eval": evaluate(model_folder, args.eval, args.eval_frames, args.eval_stride),
    }
    report["eval_seconds"] = round(time.time() - start, 1)
    (out / "result.json").write_text(json.dumps(report, indent=1) + "\n")
    for spec, result in report["eval"].items():
        print(spec, json.dumps(result["mean_percent"]))
        for scene in result["scenes"]:
            print(f"  {scene['scene']}: gt {scene['gt_consecutive']}")
            print(f"  {' ' * len(scene['scene'])}  update {scene['update']['consecutive']}")
            print(f"  {' ' * len(scene['scene'])}  render {scene['render']['consecutive']}")
    print(f"train {train_seconds:.0f} s, eval {report['eval_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
