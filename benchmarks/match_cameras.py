"""Cameras from matches (`pano3d.geometry.match_cameras`) against the model's own, on held-out scenes.

    python benchmarks/match_cameras.py /work/data/heldout6 [--sweeps 10] [--threshold 0.05] [--model M]

Each scene of the folder (`pano3d synth` layout) is predicted once with `--cameras pointmaps`
(the model's global-pointmap cameras); then the cameras are solved from matches on the
prediction's depth (all pixels with depth, unlike `predict`, which keeps the confident ones)
with the given averaging sweeps and inlier threshold. Prints per scene and the mean of the camera
protocol (`pano3d.eval.cameras`) for both, and the solve time. The ablations of docs/results.md
("Cameras from matches") are `--sweeps 0` and `--threshold 0.03 / 0.08`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

import pano3d
from pano3d.data.reader import SceneFiles, list_scene_folders
from pano3d.eval.cameras import camera_metrics, camera_scene
from pano3d.geometry.match_cameras import STRIDE, cell_descriptors, cell_points, solve_cameras
from pano3d.inference.loading import load_model
from pano3d.inference.match_cameras import descriptor_network
from pano3d.utils.machine import machine_info

KEYS = ("rra_5", "rra_15", "rra_30", "rta_15", "rta_30", "auc_30", "ate_percent_of_extent")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes")
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--sweeps", type=int, default=10)
    parser.add_argument("--threshold", type=float, default=0.05)
    args = parser.parse_args()
    torch.manual_seed(0)
    model, net = load_model(args.model), descriptor_network()
    model_stats, match_stats = [], []
    for folder in list_scene_folders(Path(args.scenes)):
        files = SceneFiles(folder)
        reads = [files.read(f, ("rgb", "pose")) for f in files.frames]
        prediction = pano3d.predict(model, [r["rgb"] for r in reads], cameras="pointmaps", precision="fp32")
        start = time.perf_counter()
        num, height, width = prediction.depth.shape
        grid = (height // STRIDE, width // STRIDE)
        descriptors = cell_descriptors(net, prediction.images, grid)
        depth, intrinsics = prediction.depth, prediction.intrinsics
        points = np.stack([cell_points(depth[i], intrinsics[i], grid) for i in range(num)])
        solved = solve_cameras(
            descriptors, points, prediction.camera_poses[0], threshold=args.threshold, sweeps=args.sweeps
        )
        seconds = time.perf_counter() - start
        truth = np.stack([r["pose"] for r in reads])
        model_stats.append(camera_scene(truth, prediction.camera_poses))
        match_stats.append(camera_scene(truth, solved.poses))
        row = {k: round(camera_metrics([match_stats[-1]])[k], 1) for k in KEYS}
        print(folder.name, f"{solved.registered.sum()}/{num} registered, {seconds:.2f} s", row, flush=True)
    out = {
        "model_cameras": {k: round(camera_metrics(model_stats)[k], 1) for k in KEYS},
        "matches": {k: round(camera_metrics(match_stats)[k], 1) for k in KEYS},
        "sweeps": args.sweeps,
        "threshold": args.threshold,
        "cpu_flags": machine_info()["cpu_flags"],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
