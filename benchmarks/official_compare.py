"""Our backbones vs the official MUSt3R / Pi3 code: same CPU, same random weights, one process.

The official code is NOT part of pano3d: point `--official-root` at a folder holding checkouts of
naver/must3r (with dust3r and croco beside it or inside it) and yyfz/Pi3, e.g. made with
`git --git-dir=<mirror> --work-tree=/tmp/official/<name> checkout -f HEAD`. Their pure-python
dependencies (roma, einops, huggingface_hub) go on `--extra-path` (a `pip install --target`
folder). Nothing of theirs is copied here.

The official models are built at their default (published) size with their own random init; ours
are built from their state_dict through our converters (`pano3d.convert.must3r.convert_checkpoint`,
`pano3d.convert.pi3.infer_pi3_config` + `build_from_state_dict`), sharing the weight storage.

Calls (the official CPU timing anchors of tests/fixtures/{must3r,pi3}/official_cpu_timing.json):
  must3r: x,pos = enc(10 frames 224x224 in [-1,1]); mem = dec(keyframes [0,2,4,6,8], None);
          raw = dec(all 10, mem, render=True). Ours: the same through `OnlineBackbone.decode`.
  pi3:    out = Pi3()(4 frames 224x224 in [0,1]). Ours: `AllToAllBackbone(images)`.

Ours runs once per float32 linear kernel of `--kernels` (`pano3d.runtime.linear_modes`: `mkl` =
plain `nn.Linear`, `onednn` = oneDNN dense weights, `numpy` = numpy's BLAS), sides
`ours_fp32_<kernel>`; `pano3d predict` runs whichever its precision probe measures fastest.
Runs are interleaved (official, ours fp32 per kernel, ours bf16, official, ...) so that a
background load hits every side alike; each side reports min over `--repeats` of wall and CPU
(process) time, the official / ours wall ratio of every round and their median (`x round`: the
VM's speed drifts by up to ~30 % between rounds, less within one), and the load average before and
after. `--streams 1 2` adds each kernel in frame streams (`pano3d.runtime.streams`). The official code refuses
bf16 without CUDA, so the bf16 ratio is against the official float32 run. Outputs: per output
tensor, max |ours - official| / max|official| (`rel_err`) and ||ours - official|| / ||official||
(`rel_err_norm`).

    python benchmarks/official_compare.py --official-root /tmp/official --extra-path /tmp/offdeps \
        --models must3r pi3 --repeats 3 -o benchmarks/results/official_compare.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import sys
import time
from argparse import Namespace
from pathlib import Path

import torch

ENC_STR = (
    "Dust3rEncoder(img_size=(224, 224), patch_size=16, embed_dim=1024, depth=24, num_heads=16, "
    "mlp_ratio=4, patch_embed='PatchEmbedDust3R', pos_embed='RoPE100')"
)
DEC_STR = (
    "MUSt3R(img_size=(224, 224), enc_embed_dim=1024, patch_size=16, embed_dim=768, output_dim=1792, "
    "depth=12, num_heads=12, mlp_ratio=4, pos_embed='RoPE100', landscape_only=False, head='Linear', "
    "feedback_type='single_mlp', memory_mode='kv')"
)


def _add_paths(root: Path, extra: list[str]) -> None:
    for path in [*extra, root / "must3r", root / "Pi3"]:
        if str(path) not in sys.path:
            sys.path.insert(0, str(path))


def rel_err(actual: torch.Tensor, expected: torch.Tensor) -> float:
    actual, expected = actual.float(), expected.float()
    return float((actual - expected).abs().max() / expected.abs().max().clamp(min=1e-30))


def rel_err_norm(actual: torch.Tensor, expected: torch.Tensor) -> float:
    actual, expected = actual.float(), expected.float()
    return float((actual - expected).norm() / expected.norm().clamp(min=1e-30))


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def setup_must3r(frames: int, size: int):
    """(official call, build ours, call ours(model), parameter count) for the MUSt3R sequence."""
    from must3r.model import Dust3rEncoder, MUSt3R  # noqa: F401  (the eval'd strings use them)

    from pano3d.backbones.online import OnlineBackbone
    from pano3d.convert.must3r import convert_checkpoint

    torch.manual_seed(0)
    enc_str = ENC_STR.replace("(224, 224)", f"({size}, {size})")
    dec_str = DEC_STR.replace("(224, 224)", f"({size}, {size})")
    enc, dec = eval(enc_str).eval(), eval(dec_str).eval()  # noqa: S307  (official constructor strings)
    ckpt = {
        "encoder": enc.state_dict(),
        "decoder": dec.state_dict(),
        "args": Namespace(encoder=enc_str, decoder=dec_str.replace("landscape_only=False, ", "")),
    }
    config, state = convert_checkpoint(ckpt)

    def build_ours():  # shares the official weight storage (assign=True)
        with torch.device("meta"):
            ours = OnlineBackbone(config)
        ours.load_state_dict(state, strict=True, assign=True)
        return ours.eval()

    images = torch.rand(frames, 3, size, size) * 2 - 1
    ts = torch.tensor([[size, size]] * frames)
    kf = list(range(0, frames, 2))

    def official():
        x, pos = enc(images, ts)
        mem, _ = dec(x[None, kf], pos[None, kf], ts[None, kf], None, render=False)
        _, raw = dec(x[None], pos[None], ts[None], mem, render=True)
        return {"raw": raw}

    def call_ours(ours):
        e = ours.encode_normalized(images[None])
        mem, _ = ours.decode(e.tokens[:, kf], e.pos[:, kf], ts[None, kf], None, render=False)
        _, raw = ours.decode(e.tokens, e.pos, ts[None], mem, render=True)
        return {"raw": raw}

    return (
        official,
        build_ours,
        call_ours,
        sum(p.numel() for p in enc.parameters()) + sum(p.numel() for p in dec.parameters()),
    )


def setup_pi3(frames: int, size: int):
    """(official call, build ours, call ours(model), parameter count) for one Pi3 forward."""
    from pi3.models.pi3 import Pi3

    from pano3d.backbones.all_to_all.loading import build_from_state_dict
    from pano3d.convert.pi3 import infer_pi3_config

    torch.manual_seed(0)
    official_model = Pi3().eval()
    state = official_model.state_dict()
    config = infer_pi3_config(state)

    def build_ours():
        return build_from_state_dict(config, state, where="official Pi3()", dtype=None).eval()

    size = size // 14 * 14
    images = torch.rand(1, frames, 3, size, size)
    keys = ("points", "local_points", "conf", "camera_poses")

    def official():
        out = official_model(images)
        return {k: out[k] for k in keys}

    def call_ours(ours):
        out = ours(images).raw
        return {k: out[k] for k in keys}

    return official, build_ours, call_ours, sum(p.numel() for p in official_model.parameters())


def available_kernels(requested: list[str]) -> list[str]:
    """The float32 linear kernels of `requested` that run on this machine (mkl always does)."""
    from pano3d.runtime.linear_modes import float32_kernels

    here = float32_kernels()
    skipped = [k for k in requested if k not in here]
    if skipped:
        print(f"linear kernels not available here, skipped: {', '.join(skipped)}")
    return [k for k in requested if k in here]


def compare(
    name: str, frames: int, size: int, repeats: int, bf16: bool, kernels: list[str], streams: list[int]
) -> dict:
    from pano3d.runtime.linear_modes import linear_mode
    from pano3d.runtime.streams import frame_streams

    official, build_ours, call_ours, params = (setup_must3r if name == "must3r" else setup_pi3)(frames, size)
    ours = build_ours()
    sides = {"official_fp32": (official, None, None, 1)}
    for count in streams:
        for kernel in kernels:
            suffix = f"_streams{count}" if count > 1 else ""
            sides[f"ours_fp32_{kernel}{suffix}"] = (lambda: call_ours(ours), None, kernel, count)
    if bf16:
        sides["ours_bf16"] = (lambda: call_ours(ours), torch.bfloat16, "onednn", 1)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in sides}
    outputs: dict[str, dict] = {}
    load_before = os.getloadavg()
    with torch.inference_mode():
        for _ in range(repeats):
            for side, (fn, dtype, kernel, count) in sides.items():
                ctx = torch.autocast("cpu", dtype=dtype) if dtype else torch.autocast("cpu", enabled=False)
                linears = linear_mode(ours, kernel) if kernel else contextlib.nullcontext()
                with ctx, linears, frame_streams(count):
                    out, wall, cpu = _timed(fn)
                outputs[side] = out
                times[side].append((wall, cpu))
                print(
                    f"  {name} {side:<25} wall {wall:7.2f} s  cpu {cpu:7.2f} s  load {os.getloadavg()[0]:.2f}"
                )
    ref = outputs["official_fp32"]
    result = {
        "model": name,
        "frames": frames,
        "size": size,
        "params": params,
        "kernels": kernels,
        "streams": streams,
        "repeats": repeats,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "sides": {},
    }
    for side in sides:
        walls = [w for w, _ in times[side]]
        cpus = [c for _, c in times[side]]
        result["sides"][side] = {
            "wall_s": walls,
            "cpu_s": cpus,
            "min_wall_s": min(walls),
            "min_cpu_s": min(cpus),
            "frames_per_s": frames / min(walls),
            "rel_err_vs_official_fp32": {k: rel_err(outputs[side][k], ref[k]) for k in ref},
            "rel_err_norm_vs_official_fp32": {k: rel_err_norm(outputs[side][k], ref[k]) for k in ref},
        }
    base = result["sides"]["official_fp32"]
    for row in result["sides"].values():
        row["speedup_wall"] = base["min_wall_s"] / row["min_wall_s"]
        row["speedup_cpu"] = base["min_cpu_s"] / row["min_cpu_s"]
        # official / ours within each round: the machine's speed drifts between rounds, less within one
        rounds = [a / b for a, b in zip(base["wall_s"], row["wall_s"])]
        row["speedup_wall_rounds"] = rounds
        row["speedup_wall_median_round"] = statistics.median(rounds)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official-root", type=Path, default=Path("/tmp/official"))
    parser.add_argument("--extra-path", nargs="*", default=[], help="folders put on sys.path (deps)")
    parser.add_argument("--models", nargs="+", default=["must3r", "pi3"], choices=["must3r", "pi3"])
    parser.add_argument("--must3r-frames", type=int, default=10)
    parser.add_argument("--pi3-frames", type=int, default=4)
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--no-bf16", action="store_true")
    parser.add_argument(
        "--kernels", nargs="+", default=["mkl", "onednn", "numpy"], choices=["mkl", "onednn", "numpy"],
        help="float32 linear kernels of ours, one side each",
    )
    parser.add_argument(
        "--streams", nargs="+", type=int, default=[1],
        help="frame-stream counts of ours (pano3d.runtime.streams; 1 = off), one side per count and kernel",
    )
    parser.add_argument(
        "-o", "--output", default=None, help="default benchmarks/results/official_compare_<cpu kind>.json"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    _add_paths(args.official_root, args.extra_path)
    from pano3d.runtime.precision import probe_bf16
    from pano3d.utils.machine import machine_info

    bf16 = not args.no_bf16 and probe_bf16(torch.device("cpu"))
    if not args.no_bf16 and not bf16:
        print("bf16 autocast is not supported on this CPU: bf16 rows skipped")
    results = []
    for name in args.models:
        frames = args.must3r_frames if name == "must3r" else args.pi3_frames
        kernels = available_kernels(args.kernels)
        results.append(compare(name, frames, args.size, args.repeats, bf16, kernels, args.streams))
    print(
        f"\n{'model':<8}{'side':<26}{'min wall s':>11}{'min cpu s':>10}{'frames/s':>9}"
        f"{'x wall':>8}{'x cpu':>7}{'x round':>8}  max rel err vs official fp32"
    )
    for r in results:
        for side, row in r["sides"].items():
            errs = ", ".join(f"{k} {v:.1e}" for k, v in row["rel_err_vs_official_fp32"].items())
            print(
                f"{r['model']:<8}{side:<26}{row['min_wall_s']:>11.2f}{row['min_cpu_s']:>10.2f}"
                f"{row['frames_per_s']:>9.2f}{row['speedup_wall']:>8.2f}{row['speedup_cpu']:>7.2f}"
                f"{row['speedup_wall_median_round']:>8.2f}  {errs}"
            )
        print(f"        load average before {r['load_average_before']} after {r['load_average_after']}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    from pano3d.utils.machine import cpu_kind

    out = Path(args.output or f"benchmarks/results/official_compare_{cpu_kind()}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    info = {"machine": machine_info(), "threads": torch.get_num_threads(), "peak_rss_mb": peak}
    out.write_text(json.dumps({**info, "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
