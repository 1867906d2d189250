"""Stage `cuda` of benchmarks/gpu_check.py: the official fixtures and `pano3d predict` on the device.

1. fixtures (tests/fixtures/{must3r,pi3,panst3r}: official-format tiny checkpoints and the official
   code's outputs), converted by `pano3d convert`, run on the device in fp32 (IEEE: TF32 off, see
   `ieee_fp32`; the error with PyTorch's TF32 defaults is reported beside it): every output within
   1e-4 (max |a - b| / max |b|, the parity tests' measure and bound) of the official one and of
   the same run on the CPU; in bf16 autocast: finite, its error reported;
2. predictions (`pano3d.inference.loading.load_model` + `predict_frames`) of the converted folders
   and the shipped model on synthetic frames: device fp32 vs CPU fp32 within 1e-4 on 99.9 % of
   the points (post-processing is a step function, so a pixel at its step may move) with >= 99.9 %
   equal labels; device bf16 vs device fp32 within the bf16 bounds of
   tests/test_inference_end_to_end.py::test_bf16_prediction_stays_near_fp32;
3. `pano3d predict` (the CLI, a separate process) on the device writes every output of
   docs/outputs.md (`pano3d.export.writer.OUTPUT_NAMES`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
FP32_TOLERANCE = 1e-4  # the parity tests' bound (tests/test_convert_*.py)
# bf16 vs fp32 predictions (tests/test_inference_end_to_end.py::test_bf16_prediction_stays_near_fp32)
BF16_P99_OF_SCALE, BF16_BULK_OF_SCALE, BF16_BULK_SHARE, BF16_LABEL_AGREEMENT = 1e-2, 3e-2, 0.99, 0.95
STREAM_ONLY = {"frames", "meta.json", "queries.npz"}  # written by `predict --stream` alone
PER_FRAME = {"semantic": ".png", "instance": ".png", "panoptic": ".png", "overlay": ".jpg"}


def rel_err(actual: torch.Tensor, expected: torch.Tensor) -> float:
    """max |actual - expected| / max |expected| (the parity tests' measure)."""
    a, b = actual.detach().double().cpu(), expected.detach().double().cpu()
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


@contextlib.contextmanager
def ieee_fp32():
    """float32 as IEEE float32 on CUDA while the context lasts: PyTorch's default runs cuDNN
    convolutions (the patch embeddings, the image branch) in TF32, about 1e-3 relative."""
    saved = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    try:
        yield
    finally:
        torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = saved


def _precision(device: str, bf16: bool):
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=bf16)


# ----------------------------------------------------------------------------- official fixtures
def must3r_outputs(folder: Path, device: str, bf16: bool) -> dict[str, torch.Tensor]:
    """The fixture's 3-call decoder sequence (tests/fixtures/must3r/README.md section 4)."""
    from pano3d.backbones.online import load_online_backbone

    model = load_online_backbone(folder, device=device).eval()
    inputs = load_file(FIXTURES / "must3r" / "inputs.safetensors")
    with torch.no_grad(), _precision(device, bf16):
        enc = model.encode_normalized(inputs["sq64.img"][None].to(device))
        x, p, t = enc.tokens, enc.pos, inputs["sq64.true_shape"][None].to(device)
        mem1, raw1 = model.decode(x[:, 0:3], p[:, 0:3], t[:, 0:3])
        mem2, raw2 = model.decode(x[:, 3:4], p[:, 3:4], t[:, 3:4], mem1)
        _, raw3 = model.decode(x[:, 3:5], p[:, 3:5], t[:, 3:5], mem2, render=True)
    return {"call1.raw": raw1, "call2.raw": raw2, "call3.raw": raw3, "call2.mem.1": mem2.layer(1)}


def pi3_outputs(folder: Path, device: str, bf16: bool) -> dict[str, torch.Tensor]:
    from pano3d.backbones.all_to_all import load_all_to_all_backbone

    model = load_all_to_all_backbone(folder, device=device)
    images = load_file(FIXTURES / "pi3" / "inputs.safetensors")["imgs"].to(device)
    with torch.no_grad(), _precision(device, bf16):
        raw = model(images).raw
    return {f"orig.{k}": raw[k] for k in ("points", "local_points", "conf", "camera_poses")}


def panst3r_outputs(folder: Path, device: str, bf16: bool) -> dict[str, torch.Tensor]:
    from pano3d.panst3r.io import load_panst3r

    model = load_panst3r(folder, device=device)
    inputs = load_file(FIXTURES / "panst3r" / "land6_inputs.safetensors")
    images = [inputs[f"img/{i}"].to(device) for i in range(len(inputs["true_shape"]))]
    with torch.no_grad(), _precision(device, bf16):
        out = model.predict(images, num_keyframes=4)
    return {"pred_logits": out.pred_logits, **{f"pred_masks/{i}": m for i, m in enumerate(out.pred_masks)}}


def panst3r_expected() -> dict[str, torch.Tensor]:
    ref = load_file(FIXTURES / "panst3r" / "land6_outputs.safetensors")
    return {k: ref[k][0] for k in ref if k == "pred_logits" or k.startswith("pred_masks/")}


def convert_fixtures(work: Path) -> dict[str, Path]:
    """The three fixture checkpoints through `pano3d convert` (PanSt3R with its tiny DINOv2 config,
    SigLIP tower and class list, as tests/support/panst3r_support.py does)."""
    from transformers import SiglipTokenizer

    from pano3d.cli.main import main

    panst3r = FIXTURES / "panst3r"
    dinov2, siglip = work / "dinov2", work / "siglip"
    for folder in (dinov2, siglip):
        folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(panst3r / "dinov2_config.json", dinov2 / "config.json")
    shutil.copy(panst3r / "siglip_text_config.json", siglip / "config.json")
    shutil.copy(panst3r / "text_encoder.safetensors", siglip / "model.safetensors")
    SiglipTokenizer(vocab_file=str(panst3r / "spiece.model"), model_max_length=16).save_pretrained(siglip)
    classes = work / "classes.txt"
    classes.write_text("wall\nfloor\nceiling\ntable\nchair\ndoor\nwindow\nbed\nsofa\ncabinet\n")
    folders = {name: work / name for name in ("must3r", "pi3", "panst3r")}
    commands = {
        "must3r": ["convert", "must3r", str(FIXTURES / "must3r" / "checkpoint.pth"), str(folders["must3r"])],
        "pi3": ["convert", "pi3", str(FIXTURES / "pi3" / "model.safetensors"), str(folders["pi3"])],
        "panst3r": [
            "convert",
            "panst3r",
            str(panst3r / "checkpoint.pth"),
            str(folders["panst3r"]),
            "--dinov2",
            str(dinov2),
            "--text-encoder",
            str(siglip),
            "--classes",
            str(classes),
        ],
    }
    for command in commands.values():
        if main(command) != 0:
            raise RuntimeError(f"pano3d {' '.join(command)} failed")
    return folders


FIXTURE_RUNS = {
    "must3r": (must3r_outputs, lambda: load_file(FIXTURES / "must3r" / "decoder_sequence_kv_fb.safetensors")),
    "pi3": (pi3_outputs, lambda: load_file(FIXTURES / "pi3" / "outputs.safetensors")),
    "panst3r": (panst3r_outputs, panst3r_expected),
}


def check_fixtures(ctx, folders: dict[str, Path]) -> None:
    rows = {}
    for name, (run, expected_of) in FIXTURE_RUNS.items():
        expected = expected_of()
        cpu = run(folders[name], "cpu", False)
        with ieee_fp32():
            device = cpu if ctx.device == "cpu" else run(folders[name], ctx.device, False)  # dry run: once
        row = {
            "vs_official": {k: rel_err(v, expected[k]) for k, v in device.items()},
            "vs_cpu": {k: rel_err(v, cpu[k]) for k, v in device.items()},
            "cpu_vs_official": {k: rel_err(v, expected[k]) for k, v in cpu.items()},
        }
        if ctx.device != "cpu":  # what a user's fp32 run gets with PyTorch's TF32 defaults (reported)
            default = run(folders[name], ctx.device, False)
            row["tf32_default_vs_official"] = {k: rel_err(v, expected[k]) for k, v in default.items()}
        if _bf16_runs(ctx.device):
            bf16 = run(folders[name], ctx.device, True)
            row["bf16_vs_official"] = {k: rel_err(v.float(), expected[k]) for k, v in bf16.items()}
            row["bf16_finite"] = all(bool(torch.isfinite(v.float()).all()) for v in bf16.values())
            ctx.check(f"{name} bf16 outputs finite", row["bf16_finite"])
        rows[name] = row
        ctx.record({"fixtures": rows})
        worst = max(max(row["vs_official"].values()), max(row["vs_cpu"].values()))
        ctx.check(
            f"{name} fp32 on {ctx.device} within {FP32_TOLERANCE:g} of official and CPU",
            worst <= FP32_TOLERANCE,
        )


def _bf16_runs(device: str) -> bool:
    from pano3d.runtime.precision import probe_bf16

    return probe_bf16(torch.device(device))


# ---------------------------------------------------------------------------------- predictions
def scene_frames(quick: bool) -> list[np.ndarray]:
    from pano3d.data.synth.generate import generate_scene

    frames, size = (3, (64, 48)) if quick else (8, (256, 192))
    return list(generate_scene(13, frames=frames, size=size).images)


def _predict(folder, device: str, precision: str, frames, resolution: int | None):
    from pano3d.inference.loading import load_model, predict_frames
    from pano3d.inference.predictor import PredictOptions

    torch.manual_seed(0)  # a backbone-only folder gets a fresh head: the same one on every device
    model = load_model(folder, device=device)
    options = PredictOptions(
        device=device,
        precision=precision,
        progress=False,
        resolution=resolution,
        max_pixels=64 * 48 if resolution else 255_000,
        render_chunk=4,
    )
    return predict_frames(model, frames, options)


def compare_predictions(a, b) -> dict:
    """Point errors of `a` against `b` (relative to b's largest |coordinate|) and label agreement."""
    scale = float(np.abs(b.points).max()) or 1.0
    error = np.linalg.norm(a.points.astype(np.float64) - b.points, axis=-1) / scale
    return {
        "points_max_rel": float(error.max()),
        "points_p99_rel": float(np.quantile(error, 0.99)),
        "points_p999_rel": float(np.quantile(error, 0.999)),
        "share_within_1e-4": float((error <= FP32_TOLERANCE).mean()),
        "share_within_3e-2": float((error <= BF16_BULK_OF_SCALE).mean()),
        "semantic_agreement": float((a.semantic == b.semantic).mean()),
        "instance_agreement": float((a.instance == b.instance).mean()),
        "poses_max_abs": float(np.abs(a.camera_poses - b.camera_poses).max()),
        "segments": [len(a.segments), len(b.segments)],
    }


def check_predictions(ctx, folders: dict[str, Path]) -> None:
    frames = scene_frames(ctx.quick)
    models = {**{k: str(v) for k, v in folders.items()}, "shipped": "pano3d-synth-small"}
    resolution = 64 if ctx.quick else None
    rows = {}
    for name, folder in models.items():
        start = time.perf_counter()
        cpu = _predict(folder, "cpu", "fp32", frames, resolution)
        with ieee_fp32():
            device = cpu if ctx.device == "cpu" else _predict(folder, ctx.device, "fp32", frames, resolution)
        row = {"fp32_device_vs_cpu": compare_predictions(device, cpu)}
        fp32 = row["fp32_device_vs_cpu"]
        ctx.check(
            f"{name} prediction fp32 on {ctx.device} = CPU",
            fp32["points_p999_rel"] <= FP32_TOLERANCE and fp32["semantic_agreement"] >= 0.999,
        )
        if _bf16_runs(ctx.device):
            bf16 = _predict(folder, ctx.device, "bf16", frames, resolution)
            row["bf16_vs_fp32_device"] = compare_predictions(bf16, device)
            row["bf16_notes"] = [n for n in bf16.notes if n.startswith("precision")]
            if name == "shipped":  # trained weights: the bounds the CPU bf16 test holds
                b = row["bf16_vs_fp32_device"]
                ctx.check(
                    "shipped prediction bf16 within the bf16 bounds",
                    b["points_p99_rel"] <= BF16_P99_OF_SCALE
                    and b["share_within_3e-2"] >= BF16_BULK_SHARE
                    and b["semantic_agreement"] >= BF16_LABEL_AGREEMENT,
                )
        row["seconds"] = round(time.perf_counter() - start, 2)
        rows[name] = row
        ctx.record({"predictions": rows})
        if ctx.left() < 20:
            ctx.record({"predictions_cut": f"time budget: stopped after {name}"})
            return


# ------------------------------------------------------------------------------------ the CLI
def check_cli(ctx) -> None:
    from PIL import Image

    from pano3d.export.writer import OUTPUT_NAMES

    photos = ctx.work / "cli_frames"
    photos.mkdir(parents=True, exist_ok=True)
    frames = scene_frames(ctx.quick)
    for i, image in enumerate(frames):
        Image.fromarray(image).save(photos / f"frame_{i:03d}.png")
    out = ctx.work / "cli_out"
    command = [
        sys.executable,
        "-m",
        "pano3d",
        "predict",
        str(photos),
        "-o",
        str(out),
        "--device",
        ctx.device,
        "--quiet",
        "--overwrite",
    ] + (["--resolution", "64"] if ctx.quick else [])
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    start = time.perf_counter()
    proc = subprocess.run(
        command, capture_output=True, text=True, env=env, cwd=ROOT, timeout=max(30.0, ctx.left() - 5)
    )
    expected = sorted(OUTPUT_NAMES - STREAM_ONLY)
    missing = [n for n in expected if not (out / n).exists()]
    per_frame = {
        d: len(list((out / d).glob(f"*{ext}"))) for d, ext in PER_FRAME.items() if (out / d).is_dir()
    }
    ctx.record(
        {
            "cli": {
                "returncode": proc.returncode,
                "seconds": round(time.perf_counter() - start, 2),
                "stderr_tail": proc.stderr[-1500:],
                "missing": missing,
                "per_frame_files": per_frame,
            }
        }
    )
    ctx.check(f"pano3d predict --device {ctx.device} exit 0", proc.returncode == 0)
    ctx.check(
        "pano3d predict wrote every output",
        not missing and all(per_frame.get(d) == len(frames) for d in PER_FRAME),
    )


def run(ctx) -> None:
    if ctx.device != "cpu" and not torch.cuda.is_available():
        raise RuntimeError(f"--device {ctx.device}: CUDA is not available here")
    folders = convert_fixtures(ctx.work / "fixtures")
    check_fixtures(ctx, folders)
    check_predictions(ctx, folders)
    check_cli(ctx)
