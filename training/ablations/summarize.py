"""The ablation table of docs/results.md from the held-out reports and validation losses of the runs.

    python training/ablations/summarize.py training/ablations/v2      # markdown table on stdout

Reads <dir>/<row>-seed<k>.json (`pano3d eval --protocol all` reports) and <dir>/val_losses.json
(`val_losses.py`); prints one row per ablation row: the mean over its seeds and, in brackets, each
seed's value, so a reader sees whether the seeds agree on a direction.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

ROWS = {
    "joint": "G + S (E+F, γ = 0.1)",
    "frozen_geometry": "frozen geometry",
    "encoder_only": "E only",
    "decoder_only": "F only",
    "gamma_1": "E+F, γ = 1",
}
# (column, path in the report's "aggregate", scale, decimals)
METRICS = [
    ("2D mIoU %", ("iggt", "miou2d"), 100, 1),
    ("mesh mIoU3D %", ("unite", "miou3d"), 100, 1),
    ("AP25 %", ("unite", "instance_agnostic", "ap25"), 100, 1),
    ("AP50 %", ("unite", "instance_agnostic", "ap50"), 100, 1),
    ("PQ %", ("pq", "pq"), 100, 1),
    ("matched mIoU %", ("iggt", "matched_miou"), 100, 1),
    ("per-view AbsRel", ("iggt", "depth_abs_rel"), 0.01, 3),
]
LOSSES = [("val. geometry loss", "val_loss_geometry"), ("val. semantic loss", "val_loss_semantic")]


def _lookup(report: dict, path: tuple[str, ...]) -> float:
    value = report["aggregate"]
    for key in path:
        value = value[key]
    return float(value)


def collect(folder: Path) -> dict[str, dict[int, dict[str, float]]]:
    """{row: {seed: {column: value}}} for every report in `folder`."""
    losses = {}
    if (folder / "val_losses.json").is_file():
        losses = json.loads((folder / "val_losses.json").read_text())
    table: dict[str, dict[int, dict[str, float]]] = {}
    for path in sorted(folder.glob("*-seed*.json")):
        match = re.fullmatch(r"(.+)-seed(\d+)", path.stem)
        if not match or match.group(1) not in ROWS:
            continue
        row, seed = match.group(1), int(match.group(2))
        report = json.loads(path.read_text())
        values = {name: _lookup(report, keys) * scale for name, keys, scale, _ in METRICS}
        for name, key in LOSSES:
            entry = losses.get(path.stem)
            if entry is not None:
                values[name] = float(entry[key])
        table.setdefault(row, {})[seed] = values
    return table


def markdown(table: dict[str, dict[int, dict[str, float]]]) -> str:
    decimals = {name: d for name, _, _, d in METRICS} | {name: 3 for name, _ in LOSSES}
    columns = [name for name, *_ in METRICS] + [name for name, _ in LOSSES]
    lines = [
        "| row (seeds) | " + " | ".join(columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for row, label in ROWS.items():
        seeds = table.get(row)
        if not seeds:
            continue
        cells = []
        for column in columns:
            values = [seeds[s][column] for s in sorted(seeds) if column in seeds[s]]
            if not values:
                cells.append("—")
                continue
            d = decimals[column]
            mean = sum(values) / len(values)
            each = " / ".join(f"{v:.{d}f}" for v in values)
            cells.append(f"{mean:.{d}f} ({each})" if len(values) > 1 else f"{mean:.{d}f}")
        lines.append(f"| {label} ({', '.join(map(str, sorted(seeds)))}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    print(markdown(collect(parser.parse_args().folder)))


if __name__ == "__main__":
    main()
