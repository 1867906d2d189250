"""Qualitative figure for docs/results.md: input, true and predicted semantics of a few frames.

    pano3d predict data/synth_heldout/scene_0000/color -o out/ --model pano3d-synth-small
    python training/plot_examples.py data/synth_heldout/scene_0000 out/ -o docs/images/heldout_examples.png

Colours are the export palette (`pano3d.export.colors`); black = no prediction / no label.
Needs matplotlib (`pip install pano3d[train]`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.eval.dataset_io import read_scene
from pano3d.export.colors import semantic_colors
from pano3d.prediction import Prediction


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path, help="GT scene folder (pano3d synth layout)")
    parser.add_argument("prediction", type=Path, help="pano3d predict output folder for its color/ frames")
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 8, 16])
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gt = read_scene(args.scene)
    pred = Prediction.load(args.prediction)
    size = gt.semantic.shape[1:][::-1]  # (W, H)
    fig, axes = plt.subplots(len(args.frames), 3, figsize=(7.5, 2.5 * len(args.frames)), squeeze=False)
    for row, frame in zip(axes, args.frames):
        predicted = Image.fromarray(semantic_colors(pred.semantic[frame])).resize(size, Image.NEAREST)
        panels = [pred.images[frame], semantic_colors(gt.semantic[frame]), np.asarray(predicted)]
        for ax, image, title in zip(row, panels, ("input", "ground truth", "pano3d-synth-small")):
            ax.imshow(image)
            ax.set_title(f"{title} (frame {frame})", fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=100)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
