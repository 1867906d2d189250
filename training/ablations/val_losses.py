"""Validation losses of finished ablation rows, all scored the same way (joint stage: geometry and
segmentation losses) on the validation scenes of their training config (--config, default
configs/ablations/base.yaml).

    python training/ablations/val_losses.py runs/ablations/joint runs/ablations/gamma_1 ... -o OUT.json

At a small training budget the masks of every row are still weak (held-out IoU near zero), while the
validation losses already separate the rows; docs/results.md reports both. OUT.json accumulates:
rows already in it whose model is older than the file are not scored again, other rows stay.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from pano3d.backbones.io import read_backbone_config
from pano3d.config import apply_overrides, load_config
from pano3d.train.config import TrainConfig
from pano3d.train.tasks import build_task

BASE = Path(__file__).resolve().parents[2] / "configs" / "ablations" / "base.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="ablation run folders (each holds model/)")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--config", type=Path, default=BASE, help="the rows' training config")
    args = parser.parse_args()
    torch.manual_seed(0)
    earlier = {}
    if args.output.is_file():  # rows scored before, whose model has not changed since, are kept
        earlier = json.loads(args.output.read_text())
    results = dict(earlier)  # rows of other runs stay in OUT.json
    for run in args.runs:
        model_time = max(p.stat().st_mtime for p in (run / "model").iterdir())
        if run.name in earlier and model_time < args.output.stat().st_mtime:
            results[run.name] = earlier[run.name]
            continue
        # the row's own head config, so that its trained head is loaded (not re-initialised)
        _, saved = read_backbone_config(run / "model")
        head = saved["head"]
        cfg = apply_overrides(
            load_config(TrainConfig, args.config),
            [
                "task.options.stage=joint",
                f"task.options.init_from={run / 'model'}",
                f"task.options.model_overrides={json.dumps({'head': head})}",
            ],
        )
        task = build_task(cfg.task)
        model = task.build_model().eval()
        results[run.name] = task.evaluate(model, torch.device("cpu"))
        print(run.name, json.dumps(results[run.name]))
    args.output.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
