"""Where `pano3d demo` spends its time: fresh processes, wall + CPU time, a CPU-time profile by phase.

Each run is a new Python process (imports included, as a user sees it) running `pano3d demo` under
`cProfile` with `time.process_time` as its clock, so the phase split is CPU time and stays
meaningful on a loaded machine (wall time does not). With several `--src` trees the runs are
interleaved (A, B, A, B, ...) so that a background load hits each side alike. The precision-probe
cache is a fresh file per side (`--cache-dir`): the first run of a side pays for the probe, later
ones read the cache. Every row records the load average and the CPU flags.

    python benchmarks/demo_speed.py --src src --repeats 2 -o benchmarks/results/demo_speed_<kind>.json
    python benchmarks/demo_speed.py --src /path/to/old/src src --repeats 2 -o ...   # A/B
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

PHASES = {  # phase -> (file suffix, function name) whose cumulative CPU time is reported
    "model load": ("model/pano3d.py", "from_pretrained"),
    "scene generation": ("synth/generate.py", "generate_scene"),
    "prediction": ("inference/predictor.py", "predict"),
    "precision choice": ("runtime/precision.py", "resolve_precision"),
    "saving outputs": ("export/writer.py", "write_outputs"),
    "evaluation": ("eval/run.py", "evaluate_dataset"),
}

CHILD = r"""
import cProfile, json, os, pstats, sys, time
out, prof_path, phases = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
load = os.getloadavg()
wall, cpu = time.perf_counter(), time.process_time()
profile = cProfile.Profile(time.process_time)
profile.enable()
try:
    from pano3d.cli.main import main
    main(["demo", "-o", out, "--quiet"])
except SystemExit:
    pass
finally:
    profile.disable()
row = {"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu,
       "load_before": load, "load_after": os.getloadavg()}
stats = pstats.Stats(profile).stats
row["cpu_by_phase_s"] = {
    name: max([v[3] for k, v in stats.items() if k[0].endswith(suffix) and k[2] == func] or [0.0])
    for name, (suffix, func) in phases.items()
}
print("ROW " + json.dumps(row))
"""


def run_once(src: str, cache: Path, workdir: Path, index: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(Path(src).resolve()), "PANO3D_PRECISION_CACHE": str(cache)}
    out = workdir / f"demo_{index}"
    args = [sys.executable, "-c", CHILD, str(out), str(workdir / f"p{index}"), json.dumps(PHASES)]
    proc = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
    rows = [line[4:] for line in proc.stdout.splitlines() if line.startswith("ROW ")]
    if proc.returncode != 0 or not rows:
        raise SystemExit(f"demo run failed ({src}):\n{proc.stderr[-2000:]}")
    return json.loads(rows[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", nargs="+", default=["src"], help="source trees to compare (PYTHONPATH)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument(
        "-o", "--output", default=None, help="default: benchmarks/results/demo_speed_<kind>.json"
    )
    args = parser.parse_args()
    sys.path.insert(0, str(Path(args.src[-1]).resolve()))
    from pano3d.utils.machine import cpu_kind, machine_info

    runs: dict[str, list[dict]] = {src: [] for src in args.src}
    with tempfile.TemporaryDirectory(prefix="pano3d-demo-speed-") as tmp:
        work = Path(tmp)
        for repeat in range(args.repeats):
            for side, src in enumerate(args.src):
                row = run_once(src, work / f"cache_{side}.json", work, repeat * len(args.src) + side)
                runs[src].append(row)
                phases = ", ".join(f"{k} {v:.1f}" for k, v in row["cpu_by_phase_s"].items())
                print(
                    f"{src}: wall {row['wall_s']:.1f} s cpu {row['cpu_s']:.1f} s "
                    f"load {row['load_before'][0]:.1f}->{row['load_after'][0]:.1f} | cpu s: {phases}"
                )
    out = Path(args.output or f"benchmarks/results/demo_speed_{cpu_kind()}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine_info(), "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
