"""Fit a model's confidence channel to the errors of its own exported points (recipe v2, phase D).

    python training/fit_confidence.py MODEL --data data/synth_pool_v2 --scenes 64 -o OUT

The method and its reasons: `pano3d.recipes.confidence_fit` (predict, align and AUROC are
`pano3d.eval`'s own code).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pano3d.recipes.confidence_fit import fit_confidence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="model folder")
    parser.add_argument("--data", type=Path, required=True, help="training scenes in the eval format")
    parser.add_argument("--scenes", type=int, default=64, help="first N scenes of --data")
    parser.add_argument("-o", "--out", type=Path, required=True, help="model folder to write")
    args = parser.parse_args()
    record = fit_confidence(args.model, args.data, args.scenes, args.out, log=lambda m: print(m, flush=True))
    print(json.dumps(record, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
