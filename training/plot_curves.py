"""Training curves of the embedded default model (docs/results.md) from the runs' `log.jsonl` files.

    python training/plot_curves.py training/synth_small_stage1/log.jsonl \
        training/synth_small_stage2/log.jsonl -o docs/images/training_curves.png

One panel per log: training losses (every logged step) and validation losses (the `eval` rows).
Needs matplotlib (`pip install pano3d[train]`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def read_log(path: Path) -> tuple[dict[str, list[tuple[int, float]]], dict[str, list[tuple[int, float]]]]:
    """-> (train series, validation series), each {metric name: [(step, value), ...]}."""
    train: dict[str, list[tuple[int, float]]] = {}
    val: dict[str, list[tuple[int, float]]] = {}
    for line in path.read_text().splitlines():
        row = json.loads(line)
        if row.get("kind") == "train":
            for key, value in row.items():
                if key.startswith("loss_"):
                    train.setdefault(key[len("loss_") :], []).append((row["step"], float(value)))
        elif row.get("kind") == "eval":
            for key, value in row.items():
                if key.startswith("val_loss_"):
                    val.setdefault(key[len("val_loss_") :], []).append((row["step"], float(value)))
    return train, val


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.logs), figsize=(6 * len(args.logs), 4), squeeze=False)
    for ax, path in zip(axes[0], args.logs):
        train, val = read_log(path)
        for name, series in train.items():
            steps, values = zip(*series)
            ax.plot(steps, values, label=f"train {name}", lw=1)
        for name, series in val.items():
            steps, values = zip(*series)
            ax.plot(steps, values, "o--", label=f"val {name}")
        ax.set_title(path.parent.name)
        ax.set_xlabel("step")
        ax.set_ylabel("loss (weighted as in the total)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
