"""What rotations does training show the model, and what is it evaluated on? (issue 27 item 3)

    python training/overfit_sampler_stats.py configs/synth_v2/phase_b_geometry.yaml \
        configs/synth_v2/phase_c_joint.yaml --items 2000 --heldout-seed 4000037 --heldout-scenes 20

For each training config: the pool scene and the frames of `--items` training items spread evenly
over the run (exactly the ones `PoolDataset` draws: same scene index, same sampler draw), then the
angle between the rotations of every view and view 0 (the reference frame of the global
pointmaps) and of every pair of views. For the held-out set (`pano3d synth --seed S --frames 16`):
the same over all frame pairs of each 16-frame scene. Also the largest consecutive-frame turn of
every scene read (trajectory jumps). With `--overlap ROOT`: how much two views of a rendered
scene share (GT depth reprojection) as a function of their rotation angle. Poses come from
`scene_layout` (no rendering: ~0.2 s a scene). Horizontal flips do not change any angle (M R M
has the angle of R).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch
import yaml

from pano3d.config import from_dict
from pano3d.data.reader import SceneFolder, list_scene_folders
from pano3d.data.sampler import SequenceSamplerConfig, sample_sequence
from pano3d.data.synth.generate import scene_layout, scene_seed
from pano3d.data.synth.pool import PoolDataset, SynthPoolConfig
from pano3d.eval.cameras import rotation_angle_deg
from pano3d.losses.two_phase import view_overlap

BINS = (0, 5, 15, 30, 60, 90, 180.01)


def relative_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle of R_a^T R_b: poses (..., 4, 4) (or rotations (..., 3, 3)) -> (...) degrees."""
    return rotation_angle_deg(np.swapaxes(a[..., :3, :3], -1, -2) @ b[..., :3, :3])


def pair_angles(poses: np.ndarray) -> np.ndarray:
    """All i < j relative-rotation angles of (N, 4, 4) poses -> (N (N - 1) / 2,) degrees."""
    i, j = np.triu_indices(len(poses), k=1)
    return relative_angle_deg(poses[i], poses[j])


def histogram(angles: np.ndarray) -> dict:
    counts, _ = np.histogram(angles, bins=BINS)
    labels = [f"{lo:g}-{hi:g}" for lo, hi in zip(BINS[:-1], np.minimum(BINS[1:], 180))]
    return {
        "n": int(angles.size),
        "percent": {k: round(100 * float(c) / max(1, angles.size), 1) for k, c in zip(labels, counts)},
        "median": round(float(np.median(angles)), 1),
        "p90": round(float(np.percentile(angles, 90)), 1),
        "max": round(float(angles.max()), 1),
    }


class PoseCache:
    def __init__(self, forced: str | None) -> None:
        self.forced = forced
        self.poses: dict[tuple[int, str], np.ndarray] = {}

    def get(self, seed: int, frames: int, size: tuple[int, int], version: str | None = None) -> np.ndarray:
        version = self.forced or version or "pano3d-synth-1"
        if (seed, version) not in self.poses:
            self.poses[seed, version] = scene_layout(seed, frames, size, version=version)[2]
        return self.poses[seed, version]


def jump_summary(all_poses: list[np.ndarray]) -> dict:
    """Largest consecutive-frame turn per scene."""
    worst = np.array([relative_angle_deg(p[:-1], p[1:]).max() for p in all_poses])
    return {
        "scenes": len(worst),
        "with_turn_over_45deg": int((worst > 45).sum()),
        "with_turn_over_88deg": int((worst > 88).sum()),
        "median_largest_turn": round(float(np.median(worst)), 1),
    }


def training_stats(path: str, items: int, cache: PoseCache) -> dict:
    raw = yaml.safe_load(open(path))
    options = raw["task"]["options"]
    pool_cfg = from_dict(SynthPoolConfig, options["pool"])
    sampler = from_dict(SequenceSamplerConfig, options.get("sampler", {}))
    total = int(raw["steps"]) * int(raw["data"]["batch_size"])
    dataset = PoolDataset(pool_cfg, sampler)
    ref, pairs, seqs_over_90, scenes = [], [], 0, {}
    for item in np.linspace(0, total - 1, items).round().astype(int):
        index = dataset.scene_index(int(item))
        seed = scene_seed(pool_cfg.seed, index)
        poses = cache.get(seed, pool_cfg.frames, tuple(pool_cfg.size), pool_cfg.generator_version)
        scenes[index] = poses
        frames = sample_sequence(list(range(pool_cfg.frames)), sampler, 0, int(item))
        seq = poses[frames]
        ref.append(relative_angle_deg(seq[:1], seq[1:]))
        pair = pair_angles(seq)
        pairs.append(pair)
        seqs_over_90 += int(pair.max() > 90)
    return {
        "config": path,
        "generator_version": cache.forced or pool_cfg.generator_version,
        "items_sampled": items,
        "items_in_run": total,
        "sampler": options.get("sampler", {}),
        "view_vs_reference": histogram(np.concatenate(ref)),
        "all_pairs": histogram(np.concatenate(pairs)),
        "sequences_with_a_pair_over_90deg_percent": round(100 * seqs_over_90 / items, 1),
        "jumps_in_scenes_read": jump_summary(list(scenes.values())),
    }


def heldout_stats(seed: int, scenes: int, frames: int, size: tuple[int, int], cache: PoseCache) -> dict:
    all_poses = [cache.get(scene_seed(seed, i), frames, size) for i in range(scenes)]
    return {
        "heldout_seed": seed,
        "scenes": scenes,
        "frames": frames,
        "view_vs_frame0": histogram(np.concatenate([relative_angle_deg(p[:1], p[1:]) for p in all_poses])),
        "all_pairs": histogram(np.concatenate([pair_angles(p) for p in all_poses])),
        "jumps": jump_summary(all_poses),
    }


def overlap_stats(roots: list[str]) -> dict:
    """Over all frame pairs (i < j) of the rendered scenes under `roots`: the share of view j's
    pixels that view i also sees (`view_overlap`, GT depth), binned by the pair's rotation angle."""
    angles, overlaps = [], []
    for root in roots:
        for folder in list_scene_folders(root):
            sample = SceneFolder(folder).read()
            poses = sample["camera_poses"].double().numpy()
            for i in range(len(poses) - 1):
                share = view_overlap(sample["depth"], sample["intrinsics"], sample["camera_poses"],
                                     torch.tensor([i]))  # fmt: skip
                angles.append(relative_angle_deg(poses[i : i + 1], poses[i + 1 :]))
                overlaps.append(share[i + 1 :].numpy())
    angles, overlaps = np.concatenate(angles), np.concatenate(overlaps)
    out = {"pairs": int(angles.size)}
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        sel = (angles >= lo) & (angles < hi)
        if sel.any():
            out[f"{lo:g}-{min(hi, 180):g}"] = {
                "pairs": int(sel.sum()),
                "median_overlap": round(float(np.median(overlaps[sel])), 3),
                "share_below_5_percent_overlap": round(float((overlaps[sel] < 0.05).mean()), 3),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("configs", nargs="*", help="training YAML files with a task.options.pool")
    parser.add_argument("--items", type=int, default=2000, help="training items read per config")
    parser.add_argument("--version", default=None,
                        help="trajectory generator of all scenes read (default: each training config's "
                        "pool.generator_version, and pano3d-synth-1, v2's held-out set, for held-out)")
    parser.add_argument("--heldout-seed", type=int, default=4000037)
    parser.add_argument("--heldout-scenes", type=int, default=20)
    parser.add_argument("--heldout-frames", type=int, default=16)
    parser.add_argument("--heldout-size", default="192x144")
    parser.add_argument("--overlap", action="append", default=[],
                        help="rendered scene roots: GT overlap vs rotation of all their frame pairs")
    parser.add_argument("-o", "--output", help="write the JSON here too")
    args = parser.parse_args(argv)
    cache = PoseCache(args.version)
    width, height = (int(v) for v in args.heldout_size.split("x"))
    report = {
        "generator_version_forced": args.version,
        "overlap_vs_rotation": overlap_stats(args.overlap) if args.overlap else None,
        "training": [training_stats(c, args.items, cache) for c in args.configs],
        "heldout": None,
    }
    if args.heldout_scenes:
        size = (width, height)
        frames = args.heldout_frames
        report["heldout"] = heldout_stats(args.heldout_seed, args.heldout_scenes, frames, size, cache)
    text = json.dumps(report, indent=1)
    print(text)
    if args.output:
        open(args.output, "w").write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
