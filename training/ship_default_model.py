"""Ship a trained model folder as the embedded default model `pano3d-synth-small`.

    python training/ship_default_model.py runs/synth_small_stage2 --recipe v1 --steps 1400
    python training/ship_default_model.py runs/phase_c_conf --recipe v2 \
        --run-dir runs/synth_v2_phase_c --confidence-from eval_val.json

The model is read from `MODEL` (a model folder, or a run folder holding `model/`). Writes
`src/pano3d/weights/pano3d-synth-small/` (config.json with a "provenance" record: recipe, data
seeds, the commit of the code that built it: a tree with uncommitted changes is refused;
model.safetensors in bfloat16, loaded as float32) and copies the run's log and
resolved config (`--run-dir`, default MODEL) to `training/pano3d-synth-small/` for the curves in
docs/results.md.

`min_confidence`, the recommended threshold of exported points: with `--confidence-from`, an IGGT
report of this model on validation scenes (`pano3d eval --protocol iggt -o REPORT`; not the
held-out ones, since choosing the threshold is a selection), it is the
confidence below which the `--drop` fraction of points lies, provided the report's AUROC shows the
confidence ranks points by error (≥ `--min-auroc`); otherwise 1.0, the confidence floor, which
keeps every point (the library default 1.5 would export none from a model whose confidence stays
at its floor).
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
from pathlib import Path

import torch

from pano3d.model import Pano3D, read_provenance
from pano3d.utils.provenance import UncommittedSourceError, source_commit

ROOT = Path(__file__).resolve().parents[1]
NAME = "pano3d-synth-small"
RECIPES = {
    "v1": {
        "steps": [
            "pano3d train configs/synth_small_stage1.yaml  (geometry only, encoder from scratch)",
            "pano3d train configs/synth_small_stage2.yaml  (joint, frozen encoder, lambda_geo 10, gamma 0.1)",
        ],
        "data_seeds": {
            "train": "scene_seed(0, i), i < 96 (data/synth_small, 24 frames at 160x160)",
            "validation": "scene_seed(1000003, i), i < 4",
            "held-out evaluation": "scene_seed(2000029, i), i < 20 (docs/results.md)",
            "demo": "scene_seed(3000017, i) (pano3d demo --scene i)",
        },
    },
    "v2": {
        "steps": [
            "pano3d train configs/synth_v2/phase_a_dense.yaml  (encoder + stem + bridge, dense losses)",
            "pano3d train configs/synth_v2/phase_b_geometry.yaml  (+ geometry decoder, MUSt3R loss)",
            "pano3d train configs/synth_v2/phase_c_joint.yaml  (joint G + S, ImageNet image branch)",
            "python training/fit_confidence.py MODEL --data data/synth_pool_v2 --scenes 64  (phase D: "
            "the confidence rows refit to the exported points' errors on training scenes)",
        ],
        "data_seeds": {
            "train": "the rolling pool of seed 10000019 (data/synth_pool_v2, `task.options.pool`)",
            "validation": "scene_seed(1000003, i), i < 4 (data/synth_val_v2)",
            "held-out evaluation": "data/synth_heldout_192, 8 scenes never used in training or selection",
            "demo": "scene_seed(3000017, i) (pano3d demo --scene i)",
        },
    },
}


def recommended_min_confidence(report: dict, drop: float, min_auroc: float) -> tuple[float, str]:
    """(threshold, why) from an IGGT eval report's aggregate confidence record."""
    record = report["aggregate"]["iggt"]["confidence"]
    auroc = float(record["auroc"])
    if auroc < min_auroc:
        return 1.0, f"AUROC {auroc:.3f} < {min_auroc}: the confidence does not rank points; keep all (1.0)"
    fractions = [float(f) for f in record["fractions"]]
    index = min(range(len(fractions)), key=lambda i: abs(fractions[i] - drop))
    threshold = float(record["thresholds"][index])
    return (
        threshold,
        f"AUROC {auroc:.3f}: drops the {fractions[index]:.0%} least confident points (C < {threshold:.7g})",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="model folder, or a run folder holding model/")
    parser.add_argument("--recipe", choices=sorted(RECIPES), required=True)
    parser.add_argument("--run-dir", type=Path, default=None, help="run folder with log.jsonl, config.yaml")
    parser.add_argument("--steps", type=int, default=None, help="steps of the last phase, for the record")
    parser.add_argument("--confidence-from", type=Path, default=None, help="IGGT eval report (JSON)")
    parser.add_argument("--drop", type=float, default=0.1, help="fraction of the points min_confidence drops")
    parser.add_argument("--min-auroc", type=float, default=0.55)
    args = parser.parse_args()
    try:  # shipped folders are built from committed code only, checked before any work
        commit = source_commit(ROOT)
    except UncommittedSourceError as exc:
        raise SystemExit(f"ship_default_model: {exc}") from None
    folder = args.model / "model" if (args.model / "model" / "config.json").is_file() else args.model
    model = Pano3D.from_pretrained(folder)
    threshold, why = 1.0, "no eval report given: keep all points (1.0)"
    if args.confidence_from is not None:
        report = json.loads(args.confidence_from.read_text())
        threshold, why = recommended_min_confidence(report, args.drop, args.min_auroc)
    model.config.min_confidence = threshold
    recipe = RECIPES[args.recipe]
    run_dir = args.run_dir or args.model
    provenance = {
        "name": NAME,
        "trained_on": "procedural scenes generated by `pano3d synth`, on 2 CPU cores; no real data",
        "recipe_version": args.recipe,
        "recipe": recipe["steps"],
        "last_phase_log": f"training/{NAME}/log.jsonl",
        "last_phase_steps": args.steps,
        "min_confidence": why,
        "data_seeds": recipe["data_seeds"],
        "commit": commit,
        "date": datetime.date.today().isoformat(),
        "weights_dtype": "bfloat16 (computed in float32)",
    }
    fitted = read_provenance(folder).get("confidence_fit")
    if fitted:  # training/fit_confidence.py's record (phase D)
        provenance["confidence_fit"] = fitted
    out = ROOT / "src" / "pano3d" / "weights" / NAME
    if out.exists():
        shutil.rmtree(out)
    model.save_pretrained(out, dtype=torch.bfloat16, provenance=provenance)
    logs = ROOT / "training" / NAME
    logs.mkdir(parents=True, exist_ok=True)
    for name in ("log.jsonl", "config.yaml"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, logs / ("run_config.yaml" if name == "config.yaml" else name))
    size = sum(p.stat().st_size for p in out.iterdir()) / 2**20
    print(f"min_confidence {threshold:.7g}: {why}")
    print(f"wrote {out} ({size:.1f} MiB) and {logs}/")


if __name__ == "__main__":
    main()
