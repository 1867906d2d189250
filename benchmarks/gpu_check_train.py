"""Stages `train`, `throughput` and `recipe` of benchmarks/gpu_check.py (thin over `pano3d.train`).

train:      configs/tiny.yaml for 50 steps under `torchrun --nproc_per_node 1` (DDP, one process),
            bf16 autocast where the device has it, deterministic; a second run is stopped by SIGTERM
            after its first checkpoint and resumed with --resume: its weights equal the unbroken
            run's bit for bit.
throughput: the default model's recipe (configs/synth_v2/phase_c_joint.yaml from the shipped
            weights): procedural scenes generated on every CPU core (`generate_dataset`, the pool's
            own seeds and layout), then `Trainer` steps/s and peak memory per batch size on those
            scenes, one run where the loader workers also generate new scenes as the pool grows,
            and the GPU recipe that follows (batch, workers, learning rates, steps for the time,
            pool growth the cores sustain) as `pano3d train` overrides.
recipe:     that recipe for `--recipe-s` seconds (SIGTERM before the end: the stop checkpoint is
            exported), the weights in bf16 split into parts <= 16 MiB under OUT/recipe/ with the
            training log; `python benchmarks/gpu_check.py --join OUT/recipe MODEL` joins them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from pano3d.config import apply_overrides, from_dict, load_config, save_config, to_dict
from pano3d.train.checkpoint import checkpoint_dirs, latest_checkpoint, load_weights
from pano3d.train.config import TrainConfig
from pano3d.train.logging import read_log

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"
RECIPE = ROOT / "configs" / "synth_v2" / "phase_c_joint.yaml"
SHIPPED = "pano3d-synth-small"
V2_BATCH = 2
PART_BYTES = 15 * 2**20  # the device tool returns files of at most 16 MiB
GPU_BATCHES = (2, 4, 8, 16, 32)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def train_command(config: Path, overrides: list[str], resume: bool = False, ddp: bool = True) -> list[str]:
    """`torchrun --nproc_per_node 1 -m pano3d train ...` (`ddp`), else `python -m pano3d train ...`."""
    launcher = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "1"] if ddp else []
    return [
        sys.executable,
        *launcher,
        "-m",
        "pano3d",
        "train",
        str(config),
        *overrides,
        *(["--resume"] if resume else []),
    ]


def _launch(command: list[str], stderr: int = subprocess.PIPE) -> subprocess.Popen:
    """A training process in its own session (so `_stop_group` reaches torchrun's workers), text output."""
    return subprocess.Popen(
        command, env=_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=stderr, text=True,
        start_new_session=True,
    )


def _stop_group(process: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    try:
        os.killpg(process.pid, sig)
    except ProcessLookupError:
        pass


def _precision(device: str) -> str:
    from pano3d.runtime.precision import probe_bf16

    return "bf16" if probe_bf16(torch.device(device)) else "fp32"


def equal_weights(a: Path, b: Path) -> tuple[bool, list[str]]:
    from safetensors.torch import load_file

    x, y = load_file(str(a)), load_file(str(b))
    differ = sorted(k for k in x if k not in y or not torch.equal(x[k], y[k]))
    return x.keys() == y.keys() and not differ, differ[:10]


# ----------------------------------------------------------------------------------- stage train
def run_tiny_ddp(ctx) -> None:
    precision = _precision(ctx.device)
    tiny = load_config(TrainConfig, TINY)
    options = {**tiny.task.options}
    common = [
        "steps=50",
        f"device={ctx.device}",
        f"precision={precision}",
        "checkpoint.every=10",
        "checkpoint.keep_last=5",
        "log.tensorboard=false",
    ]
    ctx.record({"precision": precision, "config": str(TINY.relative_to(ROOT)), "steps": 50})
    work = ctx.work / "tiny"
    unbroken, stopped = work / "unbroken", work / "stopped"
    slow = {**options, "step_sleep_s": 0.05}  # a SIGTERM lands mid-run; no effect on the maths
    start = time.perf_counter()
    # the unbroken run and the one to stop run side by side (independent processes)
    first = _launch(train_command(TINY, [*common, f"run_dir={unbroken}"]))
    slow_options = f"task.options={json.dumps(slow)}"
    process = _launch(train_command(TINY, [*common, f"run_dir={stopped}", slow_options]))
    deadline = time.time() + max(30.0, ctx.left() / 2)
    while not checkpoint_dirs(stopped) and process.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    _stop_group(process)
    err = _finish(process, 60)
    first_err = _finish(first, max(30.0, deadline - time.time()))
    info = (
        [r for r in read_log(unbroken / "log.jsonl") if r["kind"] == "info"] if first.returncode == 0 else []
    )
    ctx.record(
        {
            "unbroken": {
                "returncode": first.returncode,
                "seconds": round(time.perf_counter() - start, 2),
                "stderr_tail": first_err[-1500:],
                "start_record": info[:1],
            }
        }
    )
    ctx.check("torchrun 50 steps", first.returncode == 0 and (unbroken / "model.safetensors").is_file())
    if info:
        ctx.check("trained through DDP", bool(info[0].get("ddp")) and info[0]["world_size"] == 1)
        ctx.check(f"precision {precision}", info[0]["precision"] == precision)
    last = latest_checkpoint(stopped)
    stopped_at = int(last.name.split("-")[1]) if last else None
    ctx.record(
        {
            "stopped": {
                "returncode": process.returncode,
                "checkpoint_step": stopped_at,
                "stderr_tail": err[-1500:],
            }
        }
    )
    ctx.check(
        "stopped mid-run with a checkpoint",
        stopped_at is not None and stopped_at < 50 and not (stopped / "model.safetensors").exists(),
    )
    resumed = _launch(train_command(TINY, [*common, f"run_dir={stopped}"], resume=True))
    resumed_err = _finish(resumed, max(10.0, ctx.left() - 5))  # killed (rc -9) when out of time
    ctx.record({"resumed": {"returncode": resumed.returncode, "stderr_tail": resumed_err[-1500:]}})
    if resumed.returncode == 0 and first.returncode == 0:
        same, differ = equal_weights(unbroken / "model.safetensors", stopped / "model.safetensors")
        ctx.record({"resumed_differs_in": differ})
        ctx.check("resume is exact (equal weights)", same)
    else:
        ctx.check("resume is exact (equal weights)", False)


def _finish(process: subprocess.Popen, timeout: float) -> str:
    """Wait for `process` (killed after `timeout`); its stderr (or merged output)."""
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop_group(process, signal.SIGKILL)
        out, err = process.communicate()
    return err if err is not None else out or ""


# ------------------------------------------------------------------------------ stage throughput
def recipe_config(ctx, quick: bool, **pool) -> dict:
    """The default model's recipe as a dict (for `from_dict` / a YAML file), scratch paths in
    `ctx.work`; `quick`: the tiny model at thumbnail sizes (the CPU dry run)."""
    data = to_dict(load_config(TrainConfig, RECIPE))
    options = data["task"]["options"]
    options["init_from"] = "" if quick else SHIPPED
    options["pool"].update({"root": str(ctx.work / "pool"), **pool})
    options["val_data"].update({"root": str(ctx.work / "val"), "scenes": 1, "workers": 1})
    if quick:
        options["model"] = "tiny"
        options["model_overrides"] = {"freeze_encoder": False, "head": {"dense_aux": True}}
        options["pool"].update({"frames": 3, "size": [64, 48]})
        options["val_data"].update({"frames": 3, "size": [64, 48]})
        options["sampler"]["num_frames"] = 2
        options["transform"]["size"] = [64, 48]
        options["losses"]["two_phase"]["num_update_views"] = 1
        options["losses"]["set_criterion"].update({"num_points": 64, "match_num_points": 64})
    data.update({"device": ctx.device, "precision": _precision(ctx.device), "eval_every": 0, "threads": 0})
    data["checkpoint"].update({"every": 0, "keep_last": 1})
    data["log"].update({"every": 1, "progress": False, "tensorboard": False, "grad_norms_every": 0})
    return data


def pregenerate(ctx, data: dict, scenes: int, workers: int) -> dict:
    """Pool scenes 0..scenes-1 (the pool's seeds and layout) on `workers` processes, timed."""
    from pano3d.data.synth.pool import SynthPoolConfig
    from pano3d.data.synth.writer import generate_dataset

    pool = from_dict(SynthPoolConfig, data["task"]["options"]["pool"])
    start = time.perf_counter()
    generate_dataset(
        pool.root,
        scenes=scenes,
        frames=pool.frames,
        size=tuple(pool.size),
        seed=pool.seed,
        workers=workers,
        image_format=pool.image_format,
        mesh=False,
        progress=False,
        version=pool.generator_version,  # the pool refuses scenes of another generator
    )
    seconds = time.perf_counter() - start
    return {
        "scenes": scenes,
        "workers": workers,
        "seconds": round(seconds, 2),
        "scenes_per_s": scenes / seconds,
        "frames": pool.frames,
        "size": list(pool.size),
    }


def steady_rate(log_path: Path, skip: int) -> float | None:
    """Steps/s between the train records after the first `skip` steps (warm-up, compilation)."""
    records = [r for r in read_log(log_path) if r["kind"] == "train" and r["step"] > skip]
    if len(records) < 2:
        return None
    return (records[-1]["step"] - records[0]["step"]) / max(records[-1]["time"] - records[0]["time"], 1e-9)


def train_rate(ctx, data: dict, name: str, batch: int, workers: int, steps: int, skip: int) -> dict:
    """`Trainer(cfg).fit()` in this process for `steps` steps: steps/s, samples/s, peak memory."""
    from pano3d.train.trainer import Trainer

    run = {
        **data,
        "run_dir": str(ctx.work / name),
        "steps": steps,
        "export_path": str(ctx.work / f"{name}_export"),
    }
    run["data"] = {**data["data"], "batch_size": batch, "num_workers": workers}
    cuda = torch.device(ctx.device).type == "cuda"
    if cuda:
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    Trainer(from_dict(TrainConfig, run)).fit()
    rate = steady_rate(Path(run["run_dir"]) / "log.jsonl", skip)
    return {
        "batch": batch,
        "workers": workers,
        "steps": steps,
        "seconds": round(time.perf_counter() - start, 2),
        "steps_per_s": rate,
        "samples_per_s": rate * batch if rate else None,
        "peak_allocated_gib": torch.cuda.max_memory_allocated() / 2**30 if cuda else None,
    }


def derive_recipe(
    rates: list[dict], grow: dict | None, scenes: dict, cpus: int, budget_s: float, setup_s: float
) -> dict:
    """The GPU recipe implied by the measurements: the batch with the most samples/s (learning rates
    scaled by sqrt(batch / 2), the v2 batch), the steps that fit `budget_s` after `setup_s` of start
    and export, and a pool growth (scenes per item) the CPU cores can render while training."""
    measured = [r for r in rates if r.get("samples_per_s")]
    if not measured:
        raise RuntimeError("no batch size was measured")
    best = max(measured, key=lambda r: r["samples_per_s"])
    batch = best["batch"]
    steps_per_s = best["steps_per_s"]
    if grow and grow.get("batch") == batch and grow.get("steps_per_s"):
        steps_per_s = min(steps_per_s, grow["steps_per_s"])  # the loader's scene rendering may bound it
    workers = max(1, cpus - 1)
    render_capacity = scenes["scenes_per_s"] * workers / max(1, scenes["workers"])  # scenes/s in the loader
    per_item = min(0.25, 0.8 * render_capacity / (steps_per_s * batch))
    steps = max(10, int(steps_per_s * max(0.0, budget_s - setup_s) * 0.9))
    scale = math.sqrt(batch / V2_BATCH)
    return {
        "batch_size": batch,
        "num_workers": workers,
        "lr_scale": scale,
        "steps": steps,
        "scenes_per_item": per_item,
        "expected_steps_per_s": steps_per_s,
        "expected_samples_per_s": steps_per_s * batch,
        "budget_s": budget_s,
        "setup_s": setup_s,
        "warmup_steps": min(200, max(1, steps // 10)),
    }


def _number(value: float) -> str:
    """A float YAML reads back as a float (YAML 1.1 wants the dot: 5.0e-05, not 5e-05)."""
    return f"{value:.4e}"


def recipe_overrides(recipe: dict, data: dict) -> list[str]:
    """`pano3d train` key=value overrides of `configs/synth_v2/phase_c_joint.yaml` for `recipe`."""
    optim, scale = data["optim"], recipe["lr_scale"]
    out = [
        f"data.batch_size={recipe['batch_size']}",
        f"data.num_workers={recipe['num_workers']}",
        f"steps={recipe['steps']}",
        f"schedule.warmup_steps={recipe['warmup_steps']}",
        f"optim.lr={_number(optim['lr'] * scale)}",
        f"task.options.pool.scenes_per_item={_number(recipe['scenes_per_item'])}",
    ]
    out += [
        f"optim.groups.{name}.lr={_number(group['lr'] * scale)}" for name, group in optim["groups"].items()
    ]
    return out


def run_throughput(ctx) -> None:
    cpus = os.cpu_count() or 1
    quick = ctx.quick
    count = 2 if quick else 2 * cpus
    data = recipe_config(ctx, quick, initial_scenes=count, scenes_per_item=0.0)
    ctx.record(
        {
            "recipe_config": str(RECIPE.relative_to(ROOT)),
            "init_from": data["task"]["options"]["init_from"],
            "v2_batch": V2_BATCH,
            "cpus": cpus,
            "precision": data["precision"],
        }
    )
    scenes = pregenerate(ctx, data, count, 1 if quick else cpus)
    ctx.record({"scene_generation": scenes})
    batches, steps, skip = ((V2_BATCH,), 4, 1) if quick else (GPU_BATCHES, 30, 8)
    workers = min(8, max(1, cpus - 1))
    rates = []
    for batch in batches:
        if rates and ctx.left() < 3 * rates[-1]["seconds"] + 30:
            ctx.record({"batches_cut": f"time budget: stopped before batch {batch}"})
            break
        try:
            rates.append(train_rate(ctx, data, f"batch{batch}", batch, workers, steps, skip))
        except Exception as exc:  # out of memory (the GPU is full) or a failed run: keep what was measured
            rates.append({"batch": batch, "error": f"{type(exc).__name__}: {str(exc)[:300]}"})
            ctx.record({"rates": rates})
            break
        ctx.record({"rates": rates})
        if len(rates) > 1 and (rates[-1]["samples_per_s"] or 0) < 1.1 * (rates[-2]["samples_per_s"] or 0):
            break  # the GPU is full: a larger batch no longer adds throughput
    ctx.check("v2 batch measured", bool(rates and rates[0].get("steps_per_s")))
    measured = [r for r in rates if r.get("samples_per_s")]
    grow = None
    if measured and ctx.left() > 2 * measured[-1]["seconds"] + 20:
        best = max(measured, key=lambda r: r["samples_per_s"])
        growing = {
            **data,
            "task": {
                **data["task"],
                "options": {
                    **data["task"]["options"],
                    "pool": {**data["task"]["options"]["pool"], "scenes_per_item": 0.25},
                },
            },
        }
        try:
            grow = train_rate(ctx, growing, "growing", best["batch"], max(1, cpus - 1), steps, skip)
            grow["scenes_per_item"] = 0.25
        except Exception as exc:  # the recipe then rests on the pre-generated pool's rate
            grow = {"error": f"{type(exc).__name__}: {str(exc)[:300]}"}
        ctx.record({"growing_pool": grow})
    if measured:
        recipe = derive_recipe(
            rates, grow, scenes, cpus, ctx.args.recipe_s, setup_s=120.0 if not quick else 5.0
        )
        if quick:  # the dry run trains a few steps only
            recipe["steps"] = min(recipe["steps"], 6)
        recipe["overrides"] = recipe_overrides(recipe, data)
        recipe["pregenerate_scenes"] = max(count, int(scenes["scenes_per_s"] * (5 if quick else 30)))
        ctx.record({"recipe": recipe})
        ctx.check("recipe derived", True)


# ---------------------------------------------------------------------------------- stage recipe
def load_recipe(ctx) -> dict | None:
    path = Path(ctx.args.recipe_from) if ctx.args.recipe_from else Path(ctx.args.out) / "gpu_check.json"
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return report.get("stages", {}).get("throughput", {}).get("result", {}).get("recipe")


def split_parts(model_file: Path, out: Path, part_bytes: int = PART_BYTES) -> dict:
    """`model_file` -> out/<name>.part-NN of at most `part_bytes`; the manifest (sha256s) beside them."""
    out.mkdir(parents=True, exist_ok=True)
    blob = model_file.read_bytes()
    parts = []
    for i, offset in enumerate(range(0, len(blob), part_bytes)):
        piece = blob[offset : offset + part_bytes]
        name = f"{model_file.name}.part-{i:02d}"
        (out / name).write_bytes(piece)
        parts.append({"name": name, "bytes": len(piece), "sha256": hashlib.sha256(piece).hexdigest()})
    manifest = {
        "file": model_file.name,
        "bytes": len(blob),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "parts": parts,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def join_parts(parts_dir: Path, model_dir: Path) -> Path:
    """The inverse of `split_parts` plus the folder's config.json: a loadable model folder."""
    from pano3d.utils.atomic import atomic_dir

    manifest = json.loads((parts_dir / "manifest.json").read_text())
    blob = b"".join((parts_dir / p["name"]).read_bytes() for p in manifest["parts"])
    if hashlib.sha256(blob).hexdigest() != manifest["sha256"]:
        raise SystemExit(f"{parts_dir}: the joined parts do not match the manifest's sha256")
    with atomic_dir(model_dir) as tmp:
        (tmp / manifest["file"]).write_bytes(blob)
        (tmp / "config.json").write_bytes((parts_dir / "config.json").read_bytes())
    return model_dir


def export_checkpoint(data: dict, checkpoint: Path, folder: Path, provenance: dict) -> Path:
    """The run's model from `checkpoint`, written as a bf16 model folder by the task's own export."""
    from pano3d.train.tasks import build_task

    cfg = from_dict(TrainConfig, data)
    task = build_task(cfg.task)
    model = task.build_model()
    load_weights(checkpoint / "model.safetensors", model)
    return task.export(model, folder, dtype=torch.bfloat16, provenance=provenance)


def run_recipe(ctx) -> None:
    quick = ctx.quick
    cpus = os.cpu_count() or 1
    recipe = load_recipe(ctx)
    data = recipe_config(ctx, quick)
    # no recipe: the v2 batch, stopped by time
    overrides = recipe["overrides"] if recipe else ["steps=1000000"]
    ctx.record({"recipe": recipe, "overrides": overrides, "init_from": data["task"]["options"]["init_from"]})
    count = (recipe or {}).get("pregenerate_scenes", 2 if quick else 2 * cpus)
    data["task"]["options"]["pool"]["initial_scenes"] = count
    ctx.record({"scene_generation": pregenerate(ctx, data, count, 1 if quick else cpus)})
    data.update({"run_dir": str(ctx.work / "recipe_run")})
    data["checkpoint"].update({"every": 20 if quick else 200, "keep_last": 1})
    data["log"].update({"every": 1 if quick else 20})
    config = ctx.work / "recipe.yaml"
    save_config(from_dict(TrainConfig, data), config)
    margin = 10.0 if quick else 75.0  # export and split after the stop
    # one process without DDP: under DDP the v2 recipe stops at its first step (its depth read-out
    # gets no gradient with dense_aux.depth_weight 0; benchmarks/README.md)
    process = _launch(train_command(config, overrides, ddp=False), stderr=subprocess.STDOUT)
    while process.poll() is None and ctx.left() > margin:
        time.sleep(0.5)
    stopped_by_time = process.poll() is None
    if stopped_by_time:
        _stop_group(process)
    output = _finish(process, 60)
    run_dir = Path(data["run_dir"])
    last = latest_checkpoint(run_dir)
    ctx.record(
        {
            "train": {
                "returncode": process.returncode,
                "stopped_by_time": stopped_by_time,
                "checkpoint": last.name if last else None,
                "output_tail": output[-2000:],
                "error_lines": [ln for ln in output.splitlines() if "error" in ln.lower()][:5],
            }
        }
    )
    if last is None:
        ctx.check("recipe trained", False)
        return
    run_cfg = to_dict(apply_overrides(from_dict(TrainConfig, data), overrides))
    provenance = {
        "name": "gpu recipe",
        "init_from": data["task"]["options"]["init_from"],
        "recipe": str(RECIPE.relative_to(ROOT)),
        "overrides": overrides,
        "checkpoint": last.name,
        "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
    }
    folder = export_checkpoint(run_cfg, last, ctx.work / "recipe_model", provenance)
    out = Path(ctx.args.out) / "recipe"
    manifest = split_parts(folder / "model.safetensors", out, part_bytes=256 * 2**10 if quick else PART_BYTES)
    (out / "config.json").write_bytes((folder / "config.json").read_bytes())
    (out / "log.jsonl").write_bytes((run_dir / "log.jsonl").read_bytes())
    train = [r for r in read_log(run_dir / "log.jsonl") if r["kind"] == "train"]
    ctx.record(
        {
            "manifest": manifest,
            "steps_done": train[-1]["step"] if train else 0,
            "last_loss": train[-1].get("loss") if train else None,
        }
    )
    ctx.check("recipe trained", bool(train))
    ctx.check("parts <= 16 MiB", all(p["bytes"] <= 16 * 2**20 for p in manifest["parts"]))
