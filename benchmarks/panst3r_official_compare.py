"""Our PanSt3R vs the official naver/panst3r code: same CPU, same random full-size weights, one process.

The official code is NOT part of pano3d: point `--panst3r-root` at a checkout of naver/panst3r and
`--official-root` at the folder holding the naver/must3r checkout (with dust3r and croco inside it,
as for `benchmarks/official_compare.py`). Pure-python dependencies (roma, einops, ...) go on
`--extra-path` (a `pip install --target` folder). Nothing of theirs is copied here.

Stand-ins registered before the official import (none of them is on the timed path):
`torchvision.transforms` with `Normalize` only (same math as torchvision's: `(x - mean) / std`; the
only torchvision use of the call sequence; the CPU torch here has no matching torchvision wheel),
and empty `must3r.demo.inference` / `panst3r.engine.retrieval` modules (retrieval only, which needs
asmk / faiss / cv2; `use_retrieval=False`). `panst3r.model.dino.get_dinov2_model` (official: a hub
download) returns `transformers.Dinov2Model` with the facebook/dinov2-large config values
(`pano3d.panst3r.config.Dinov2Config` defaults) and its random init.

Models: the official `PanSt3R` built from the constructor strings of configs/base.yaml (v1) and
configs/base_v2.yaml (v2) (full size: MUSt3R ViT-L encoder + 12-layer decoder, DINOv2-L, panoptic
decoder), random init of the official constructors, `torch.manual_seed(0)`. Class embeddings:
`--classes` random unit vectors (the official fixed-vocab dict; ours the same tensor). Ours is built
from `{"weights": state_dict(), "args": ...}` through `pano3d.convert.panst3r.convert_checkpoint`,
sharing the weight storage (`load_state_dict(assign=True)`).

Call sequence (the demo's `get_reconstructed_scene`, max_bs=1, float32, no autocast):
  official: pts, pan = PanSt3R.forward_inference_multi_ar(imgs, true_shape, classes, num_keyframes=k,
            use_retrieval=False, max_bs=1, outdevice="cpu"); panoptic_inference_{v1|v2}(pan logits,
            masks, sizes, multi_ar=True); must3r postprocess(pts[i][0], NORM_EXP) per view.
  ours:     `PanSt3R.predict` (the official-order port, whose steps `pano3d predict` runs through
            `pano3d.inference.panst3r.PanSt3RRunner`) + `panoptic_postprocess` + `postprocess_raw`.
Frames: `--frames` random images in [-1, 1] of `--height` x `--width` (default 384 x 512, the
512-res landscape shape of the demo), `--keyframes` linspace keyframes.

Ours runs once per float32 linear kernel of `--kernels` (`pano3d.runtime.linear_modes`: `mkl` =
plain `nn.Linear`, `onednn`, `numpy` = numpy's BLAS), sides `ours_fp32_<kernel>`; `pano3d predict`
runs whichever its precision probe measures fastest. Runs are interleaved (official, ours per
kernel, official, ...), each side reports min over `--repeats` of wall and process CPU time and
the official / ours wall ratio of every round with their median (`x round`); the load average is
recorded before and after. `--flops` first counts every side's FLOPs (`torch.utils.flop_counter`,
ours on plain `nn.Linear`), per module, so the time ratio can be read against the work ratio.
Outputs: per tensor max |ours - official| / max|official| (`rel_err`) and the norm ratio
(`rel_err_norm`); label maps and segment lists after post-processing compared for equality.

    python benchmarks/panst3r_official_compare.py --panst3r-root /tmp/official/naver+panst3r \
        --official-root /tmp/official --extra-path /tmp/offdeps --versions v1 v2 --threads 1 \
        --kernels mkl numpy    # -o default: benchmarks/results/panst3r_official_compare_<cpu kind>.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import types
from argparse import Namespace
from pathlib import Path

import torch
from official_compare import _timed, rel_err, rel_err_norm

ENCODER = "Dust3rEncoder(img_size=[512, 512], patch_embed='PatchEmbedDust3R')"
DECODER = "MUSt3R(img_size=[512, 512], feedback_type='single_mlp', memory_mode='norm_y')"
DINO = "DinoV2Encoder()"
PANOPTIC = {
    "v1": (
        "PanopticDecoder(input_mixer=None, upscaler=PixelShuffleUpscaler(input_dim=2816), "
        "label_mode='sigmoid', text_encoder='siglip')"
    ),
    "v2": (
        "PanopticDecoder(input_mixer=InputMixer(img_size=[512, 512], patch_size=16, in_dim=2816, "
        "hidden_dim=768, num_heads=12, num_layers=3, ff_dim_mult=4), upscaler=LoftUpUpscaler("
        "input_dim=768, dim=384, output_stride=2, patch_size=16), mask_dim=384, label_mode='sigmoid', "
        "text_encoder='siglip')"
    ),
}
POSTPROCESS = {"v1": "standard_v1", "v2": "standard_v2"}


class _Normalize(torch.nn.Module):
    """torchvision.transforms.Normalize on a (..., 3, H, W) tensor: (x - mean) / std."""

    def __init__(self, mean, std) -> None:
        super().__init__()
        self.mean, self.std = mean, std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.as_tensor(self.mean, dtype=x.dtype).view(-1, 1, 1)
        std = torch.as_tensor(self.std, dtype=x.dtype).view(-1, 1, 1)
        return x.clone().sub_(mean).div_(std)


def cpu_kind() -> str:
    """The widest matrix / vector extension in /proc/cpuinfo: "amx", "avx512", "avx2", else "cpu"."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return "cpu"
    for kind in ("amx", "avx512", "avx2"):
        if any(f.startswith(kind) for f in flags):
            return kind
    return "cpu"


def _import_official(panst3r_root: Path, must3r_root: Path, extra: list[str]):
    """-> the official `panst3r.panst3r` module (stand-ins: module docstring)."""
    import transformers  # noqa: F401  (imported before the torchvision stand-in: it must see none)

    for path in [*extra, must3r_root, panst3r_root / "src"]:
        if str(path) not in sys.path:
            sys.path.insert(0, str(path))
    try:
        import torchvision  # noqa: F401
    except ImportError:
        vision, transforms = types.ModuleType("torchvision"), types.ModuleType("torchvision.transforms")
        transforms.Normalize = _Normalize
        vision.transforms = transforms
        sys.modules.update({"torchvision": vision, "torchvision.transforms": transforms})
    for name, attr in (("must3r.demo.inference", "farthest_point_sampling"),
                       ("panst3r.engine.retrieval", "PanSt3RRetriever")):  # fmt: skip
        module = types.ModuleType(name)
        setattr(module, attr, None)
        sys.modules.setdefault(name, module)
    import panst3r.model.dino as dino
    from transformers import Dinov2Config as HFConfig
    from transformers import Dinov2Model

    from pano3d.config import to_dict
    from pano3d.panst3r.config import Dinov2Config

    def get_dinov2_model(model_path="facebook/dinov2-large"):
        assert model_path == "facebook/dinov2-large", model_path
        values = {k: int(v) if k == "mlp_ratio" else v for k, v in to_dict(Dinov2Config()).items()}
        return Dinov2Model(HFConfig(**values, hidden_act="gelu")).eval()

    dino.get_dinov2_model = get_dinov2_model
    import panst3r.panst3r as official

    return official


def build_pair(official, version: str, num_classes: int):
    """-> (official PanSt3R, build ours (a new `PanSt3R` sharing its weights on each call), class names)."""
    from pano3d.convert.panst3r import convert_checkpoint
    from pano3d.panst3r.io import build_panst3r

    torch.manual_seed(0)
    namespace = vars(official)
    texts = {"must3r_encoder": ENCODER, "must3r_decoder": DECODER, "dino_encoder": DINO,
             "panoptic_decoder": PANOPTIC[version]}  # fmt: skip
    modules = {k: eval(v, namespace) for k, v in texts.items()}  # noqa: S307  (official constructor strings)
    model = official.PanSt3R(**modules, postprocess_default=POSTPROCESS[version]).eval()
    names = [f"class {i}" for i in range(num_classes)]
    embeddings = torch.nn.functional.normalize(torch.randn(num_classes, 768), dim=-1)
    model.panoptic_decoder.text_encoder.class_embeddings = dict(zip(names, embeddings))
    checkpoint = {
        "weights": model.state_dict(),
        "args": Namespace(**texts, postprocess_default=POSTPROCESS[version]),
    }
    config, state = convert_checkpoint(checkpoint, embed=lambda kind: (names, embeddings))
    return model, lambda: build_panst3r(config, state, "official PanSt3R state_dict"), names


def official_call(official, model, images, names, keyframes: int, method: str) -> dict:
    """The demo's call sequence (module docstring) -> named outputs."""
    from must3r.engine.inference import postprocess
    from panst3r.engine.postprocess import panoptic_inference_v1, panoptic_inference_v2

    true_shape = torch.tensor([list(im.shape[-2:]) for im in images], dtype=torch.int32)
    activation = official.get_pointmaps_activation(model.must3r_decoder)
    pts, pan = model.forward_inference_multi_ar(
        images, true_shape, names, num_keyframes=keyframes, use_retrieval=False, max_bs=1, outdevice="cpu"
    )
    fn = panoptic_inference_v1 if method == "standard_v1" else panoptic_inference_v2
    result = fn(pan["pred_logits"], list(pan["pred_masks"]), true_shape.numpy(), label_mode="sigmoid",
                device="cpu", multi_ar=True)[0]  # fmt: skip
    points = [postprocess(p[0][None], pointmaps_activation=activation) for p in pts]
    out = {"pred_logits": pan["pred_logits"][0], "out_queries": pan["out_queries"][:, 0]}
    for i, (p, m) in enumerate(zip(pts, pan["pred_masks"])):
        out[f"raw/{i}"], out[f"pred_masks/{i}"] = p[0], m[0]
        out[f"points/{i}"], out[f"conf/{i}"] = points[i]["pts3d"][0], points[i]["conf"][0]
    return {"tensors": out, "pan": result["pan"], "segments": result["segments_info"]}


@torch.no_grad()
def ours_call(model, images, keyframes: int, method: str) -> dict:
    from pano3d.backbones.online.pointmap_head import postprocess_raw
    from pano3d.panst3r.postprocess import panoptic_postprocess

    run = model.predict(images, keyframes, class_embeddings=model.class_embeddings)
    raw, logits = [r.cpu() for r in run.raw], run.pred_logits.cpu()
    sizes = [tuple(im.shape[-2:]) for im in images]
    panoptic = panoptic_postprocess(method, logits, [m.cpu() for m in run.native_masks()], sizes)
    geometry = postprocess_raw(torch.stack(raw), model.config.backbone.pointmap_activation)
    out = {"pred_logits": logits, "out_queries": run.out_queries.cpu()}
    for i in range(len(images)):
        out[f"raw/{i}"], out[f"pred_masks/{i}"] = raw[i], run.pred_masks[i].cpu()
        out[f"points/{i}"], out[f"conf/{i}"] = geometry["points"][i], geometry["conf"][i]
    segments = [{k: s[k] for k in ("id", "query_id", "category_id")} for s in panoptic.segments]
    return {"tensors": out, "pan": panoptic.pan, "segments": segments}


def _top_ops(prof, side: str, rows: int = 15) -> list[dict]:
    """The ops of a torch.profiler run with the most self CPU time (printed and returned)."""
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1
    top = [{"op": e.key, "self_cpu_s": e.self_cpu_time_total / 1e6, "share": e.self_cpu_time_total / total,
            "calls": e.count} for e in events[:rows]]  # fmt: skip
    print(f"  {side}: top ops by self CPU time")
    for row in top:
        print(
            f"    {row['op']:<44}{row['self_cpu_s']:9.2f} s {100 * row['share']:5.1f} %  {row['calls']} calls"
        )
    return top


def _summary(head: dict, times: dict, outputs: dict) -> dict:
    """Timings and output comparison of the repeats run so far."""
    ref = outputs["official_fp32"]
    result = {**head, "repeats_done": len(times["official_fp32"]), "load_average_after": os.getloadavg()}
    result["sides"] = {}
    for side, got in outputs.items():
        walls, cpus = [w for w, _ in times[side]], [c for _, c in times[side]]
        result["sides"][side] = {
            "wall_s": walls, "cpu_s": cpus, "min_wall_s": min(walls), "min_cpu_s": min(cpus),
            "rel_err_vs_official_fp32": {k: rel_err(got["tensors"][k], v) for k, v in ref["tensors"].items()},
            "rel_err_norm_vs_official_fp32": {
                k: rel_err_norm(got["tensors"][k], v) for k, v in ref["tensors"].items()
            },
            "label_maps_equal": all(torch.equal(a, b.to(a.dtype)) for a, b in zip(got["pan"], ref["pan"])),
            "segments_equal": got["segments"] == ref["segments"],
            "segments": len(got["segments"]),
        }  # fmt: skip
    base = result["sides"]["official_fp32"]
    for row in result["sides"].values():
        row["speedup_wall"] = base["min_wall_s"] / row["min_wall_s"]
        row["speedup_cpu"] = base["min_cpu_s"] / row["min_cpu_s"]
        # official / ours within each round: the machine's speed drifts between rounds, less within one
        rounds = [a / b for a, b in zip(base["wall_s"], row["wall_s"])]
        row["speedup_wall_rounds"] = rounds
        row["speedup_wall_median_round"] = statistics.median(rounds)
    return result


def count_flops(fn) -> dict:
    """FLOPs of one call by `torch.utils.flop_counter` (matmuls, convolutions, attention; ours must
    run plain `nn.Linear`: numpy / oneDNN linears are invisible to it): total and per module down to
    depth 3 of the module tree, in GFLOP."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    per_module = {
        name: sum(counts.values()) / 1e9
        for name, counts in counter.get_flop_counts().items()
        if name.count(".") <= 3 and name != "Global"
    }
    return {"total_gflop": counter.get_total_flops() / 1e9, "per_module_gflop": per_module}


def compare(official, version: str, args, save) -> dict:
    """Interleaved runs of every side; `save(result)` after each repeat (an interrupted run keeps
    what it measured)."""
    from pano3d.runtime.linear_modes import float32_kernels, linear_mode

    model, build_ours, names = build_pair(official, version, args.classes)
    ours = build_ours()
    method = POSTPROCESS[version]
    torch.manual_seed(1)
    images = [torch.rand(3, args.height, args.width) * 2 - 1 for _ in range(args.frames)]
    sides = {"official_fp32": lambda: official_call(official, model, images, names, args.keyframes, method)}
    kernels = [k for k in args.kernels if k in float32_kernels()]

    def ours_with(kernel: str):
        def run():
            with linear_mode(ours, kernel):
                return ours_call(ours, images, args.keyframes, method)

        return run

    for kernel in kernels:
        sides[f"ours_fp32_{kernel}"] = ours_with(kernel)
    head = {
        "version": version, "frames": args.frames, "keyframes": args.keyframes,
        "size": [args.height, args.width], "classes": args.classes, "postprocess": method,
        "params": sum(p.numel() for p in model.parameters()), "kernels": kernels,
        "repeats": args.repeats, "load_average_before": os.getloadavg(),
    }  # fmt: skip
    times: dict[str, list] = {k: [] for k in sides}
    outputs: dict[str, dict] = {}
    result: dict = {}
    if args.flops:  # official vs ours on plain nn.Linear (the only kernel the counter sees)
        with torch.inference_mode():
            head["flops"] = {"official_fp32": count_flops(sides["official_fp32"]),
                             "ours_fp32_mkl": count_flops(ours_with("mkl"))}  # fmt: skip
        for side, row in head["flops"].items():
            print(f"  {version} {side:<16} {row['total_gflop']:10.1f} GFLOP", flush=True)
    with torch.inference_mode():
        for _ in range(args.repeats):
            for side, fn in sides.items():
                if args.profile:
                    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
                        out, wall, cpu = _timed(fn)
                    head.setdefault("profile_top_ops", {})[side] = _top_ops(prof, side)
                else:
                    out, wall, cpu = _timed(fn)
                outputs[side] = out
                times[side].append((wall, cpu))
                line = f"  {version} {side:<16} wall {wall:7.2f} s  cpu {cpu:7.2f} s"
                print(f"{line}  load {os.getloadavg()[0]:.2f}", flush=True)
            result = _summary(head, times, outputs)
            save(result)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--panst3r-root", type=Path, default=Path("/tmp/official/naver+panst3r"))
    parser.add_argument("--official-root", type=Path, default=Path("/tmp/official"), help="holds must3r/")
    parser.add_argument("--extra-path", nargs="*", default=[], help="folders put on sys.path (deps)")
    parser.add_argument("--versions", nargs="+", default=["v1", "v2"], choices=["v1", "v2"])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--keyframes", type=int, default=2)
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--classes", type=int, default=100, help="random class embeddings")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--kernels",
        nargs="+",
        default=["mkl", "onednn", "numpy"],
        choices=["mkl", "onednn", "numpy"],
        help="float32 linear kernels of ours, one side each (those that do not run here are skipped)",
    )
    parser.add_argument("--profile", action="store_true", help="torch.profiler top ops of every run (slower)")
    parser.add_argument(
        "--flops", action="store_true", help="count each side's FLOPs first (one more call each)"
    )
    parser.add_argument(
        "-o", "--output", default=None, help="default benchmarks/results/panst3r_official_compare_<kind>.json"
    )
    args = parser.parse_args()
    if not (args.panst3r_root / "src" / "panst3r").is_dir():
        parser.error(f"no naver/panst3r checkout at {args.panst3r_root} (--panst3r-root)")
    if not (args.official_root / "must3r" / "must3r").is_dir():
        parser.error(f"no naver/must3r checkout at {args.official_root / 'must3r'} (--official-root)")
    if args.threads:
        torch.set_num_threads(args.threads)
    official = _import_official(args.panst3r_root, args.official_root / "must3r", args.extra_path)
    import transformers

    from pano3d.utils.machine import machine_info

    out = Path(args.output or f"benchmarks/results/panst3r_official_compare_{cpu_kind()}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    results: list[dict] = []

    def save(partial: dict) -> None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        info = {"machine": machine_info(), "transformers": transformers.__version__,
                "threads": torch.get_num_threads(), "peak_rss_mb": peak}  # fmt: skip
        tmp = out.with_suffix(".tmp")
        tmp.write_text(
            json.dumps({**info, "argv": sys.argv[1:], "results": [*results, partial]}, indent=2) + "\n"
        )
        tmp.replace(out)

    for version in args.versions:
        results.append(compare(official, version, args, save))
    header = f"{'side':<17}{'min wall s':>11}{'min cpu s':>10}{'x wall':>8}{'x cpu':>7}{'x round':>8}"
    print(f"\n{'':<4}{header}  equal maps/segments")
    for r in results:
        for side, row in r["sides"].items():
            worst = max(row["rel_err_vs_official_fp32"].values())
            print(
                f"{r['version']:<4}{side:<17}{row['min_wall_s']:>11.2f}{row['min_cpu_s']:>10.2f}"
                f"{row['speedup_wall']:>8.2f}{row['speedup_cpu']:>7.2f}"
                f"{row['speedup_wall_median_round']:>8.2f}  {row['label_maps_equal']}/"
                f"{row['segments_equal']} ({row['segments']} segments), max rel err {worst:.1e}"
            )
        print(f"    load average before {r['load_average_before']} after {r['load_average_after']}")


if __name__ == "__main__":
    main()
