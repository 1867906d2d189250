"""Precision of a run: fp32 (MKL, oneDNN or numpy-BLAS linears, chosen by measurement), bf16, int8.

`resolve_precision(requested, device, model=...)` is the one place that decides, for inference
(`Predictor`, `predict_stream_to_folder`) and training (`Trainer`):
- `fp32`: float32. On CPU inference the linear kernel (MKL sgemm, oneDNN or numpy's BLAS, each
  with or without frame streams) is the fastest of them on the model's real shapes; they compute
  the same function (≤ 1e-5 apart), so the choice changes speed, not outputs.
- `auto` (the default): for inference exactly `fp32`, on every device. A precision that changes
  the outputs (bf16: 3e-3 to 9e-3 per block; int8: up to 3e-2, 0.1-0.2 % of pixel classes) is
  never chosen silently: a researcher comparing two runs, two machines or two frame counts gets
  the same labels. Training: on CPU fp32 vs bf16 autocast timed forward + backward (the faster
  wins), on CUDA bf16 where `torch.cuda.is_bf16_supported()` (mixed-precision training; the
  choice is in the training log).
- `bf16`: opt-in; bf16 autocast where it runs (else fp32 with a warning); oneDNN linears, prepacked.
- `int8`: opt-in, CPU inference only: dynamic int8 linears in the transformer blocks
  (`pano3d.runtime.linear_modes`).

The CPU kernel probe times the model's own blocks (`pano3d.runtime.workload`) at a fixed
`PROBE_BATCH` frames per call and the run's patch grid rounded to a resolution bucket
(`workload.bucketed`), so one model on one machine gets one choice per resolution bucket, whatever
the number of frames. The result is cached (`pano3d.runtime.probe_cache`, keyed by CPU model and
flags, torch version, threads, the candidate list and the bucketed workload): the probe runs once
per machine + software + model + bucket. The choice and every measured time go into
`Precision.notes` (predictions' notes, the training log). Error = ||out - ref|| / ||ref|| over
each probed item (a block's residual update, a linear's output), the maximum over items.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import torch
from torch import nn

from pano3d.errors import UserError
from pano3d.layers.blas_linear import blas_label
from pano3d.runtime import probe_cache
from pano3d.runtime.linear_modes import float32_kernels, int8_supported, linear_mode
from pano3d.runtime.streams import frame_streams
from pano3d.runtime.workload import Workload, bucketed, default_grid, item_runner, model_workload
from pano3d.utils.machine import cpu_model_and_flags

REQUESTS = ("auto", "fp32", "bf16", "int8")
PROBE_VERSION = 4  # 3: candidates with frame streams; 4: bucketed workloads, auto = fp32 kernels
# Largest probe error each candidate may have and still be chosen by the probe (docs/performance.md):
# fp32 kernels must compute the same function; bf16 measured 3e-3 to 8e-3 per block; int8 is held
# to the error that left the demo segmentation and depth unchanged. Only fp32 kernels are probed
# for inference (`auto` = `fp32`); bf16 and int8 stay in `choose`'s tables for training and tests.
ERROR_BOUNDS = {"fp32": 1e-5, "fp32+onednn": 1e-5, "fp32+numpy": 1e-5, "bf16": 2e-2, "int8": 3e-2}
LABELS = {
    "fp32": "fp32 (MKL linears)",
    "fp32+onednn": "fp32 (oneDNN linears)",
    "fp32+numpy": "fp32 (numpy BLAS linears)",
    "bf16": "bf16",
    "int8": "int8",
}


# a candidate's variant that splits the frames of a call over frame streams (`pano3d.runtime.streams`)
STREAMS = "+streams"


def base_name(name: str) -> str:
    """The candidate without its frame-streams variant suffix."""
    return name.removesuffix(STREAMS)


def uses_streams(name: str) -> bool:
    return name.endswith(STREAMS)


def candidate_streams(name: str) -> int:
    """Frame streams a candidate runs with: the thread count for a streams variant, else 1."""
    return torch.get_num_threads() if uses_streams(name) else 1


def error_bound(name: str) -> float:
    return ERROR_BOUNDS[base_name(name)]


def label(name: str) -> str:
    """A candidate's name for notes; numpy's BLAS is named with its library and kernel set."""
    base = base_name(name)
    text = f"fp32 ({blas_label()} linears)" if base == "fp32+numpy" else LABELS[base]
    return text + (f", {candidate_streams(name)} frame streams" if uses_streams(name) else "")


# the linear mode (`pano3d.runtime.linear_modes`) each candidate runs its linears in
LINEARS = {"fp32": "mkl", "fp32+onednn": "onednn", "fp32+numpy": "numpy", "bf16": "onednn", "int8": "int8"}
STOP_FACTOR = 2.0  # a candidate is dropped once its partial time exceeds this x the best total


@dataclass
class Precision:
    """The resolved precision of a run: `dtype` is the autocast dtype (None: float32 compute);
    `linears` how CPU inference runs the linears ("mkl", "onednn", "numpy" or "int8")."""

    device_type: str
    dtype: torch.dtype | None
    linears: str = "mkl"
    streams: int = 1  # frame streams of CPU inference (`pano3d.runtime.streams`); 1 = off
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        if self.linears == "int8":
            return "int8"
        return "bf16" if self.dtype is torch.bfloat16 else "fp32"

    def autocast(self) -> contextlib.AbstractContextManager:
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    @contextlib.contextmanager
    def applied(self, model: nn.Module) -> Iterator[None]:
        """For an inference run of `model`: its linears as chosen (CPU only; restored on exit)."""
        if self.device_type != "cpu":
            yield
            return
        prepack = self.dtype is torch.bfloat16
        with linear_mode(model, self.linears, prepack=prepack), frame_streams(self.streams):
            yield


def probe_bf16(device: torch.device) -> bool:
    """True when bf16 autocast *works* on `device` (not whether it is fast); never raises."""
    try:
        if device.type == "cuda":
            if not torch.cuda.is_bf16_supported():
                return False
        a = torch.ones(4, 4, device=device)
        with torch.autocast(device.type, dtype=torch.bfloat16):
            out = a @ a
        return out.dtype == torch.bfloat16 and bool(torch.isfinite(out.float()).all())
    except Exception:  # any failure (unsupported op, old CPU, missing kernel) means "no"
        return False


def _from_name(name: str, device: torch.device) -> Precision:
    base = base_name(name)
    dtype = torch.bfloat16 if base == "bf16" else None
    return Precision(device.type, dtype, LINEARS[base], candidate_streams(name))


def cpu_candidates(requested: str, train: bool) -> list[str]:
    """The candidates a CPU run of `requested` chooses among (fp32 + MKL first: the reference)."""
    if train:
        return ["fp32", "bf16"] if requested == "auto" and probe_bf16(torch.device("cpu")) else ["fp32"]
    # inference: `auto` = `fp32`, the output-preserving kernels only (bf16 / int8 are opt-in)
    names = ["fp32"] + [f"fp32+{kernel}" for kernel in float32_kernels() if kernel != "mkl"]
    if torch.get_num_threads() > 1:  # each one also with the frames of a call split over streams
        names += [name + STREAMS for name in names]
    return names


# ---------------------------------------------------------------------------------- measuring
@dataclass
class ProbeResult:
    """Per candidate: estimated seconds of one pass (a lower bound where `stopped`) and error."""

    seconds: dict[str, float]
    errors: dict[str, float]
    stopped: list[str] = field(default_factory=list)
    cached_at: str | None = None

    def to_json(self) -> dict:
        return {"seconds": self.seconds, "errors": self.errors, "stopped": self.stopped}


@contextlib.contextmanager
def _candidate(model: nn.Module, name: str, train: bool) -> Iterator[None]:
    mode = "mkl" if train else LINEARS[base_name(name)]
    dtype = torch.bfloat16 if base_name(name) == "bf16" else None
    with linear_mode(model, mode, prepack=dtype is not None and not train):
        grad = torch.enable_grad() if train else torch.inference_mode()
        with grad, torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
            yield


def _one_call(run: Callable[[], torch.Tensor], train: bool, timer: Callable[[], float]):
    start = timer()
    out = run()
    if train and out.requires_grad:  # blocks of a frozen part have nothing to back-propagate
        out.float().square().mean().backward()
    return timer() - start, out.detach().float()


def measure(
    model: nn.Module,
    workload: Workload,
    candidates: list[str],
    train: bool = False,
    timer: Callable[[], float] = time.perf_counter,
    repeats: int = 2,
) -> ProbeResult:
    """Time every candidate on `workload` (one warm-up call + `repeats`, min per item, weighted by
    the item counts); errors against the first candidate's outputs."""
    params = list(model.parameters())
    saved_grads = [p.grad for p in params]
    seconds: dict[str, float] = {}
    errors: dict[str, float] = {}
    stopped: list[str] = []
    references: dict[int, torch.Tensor] = {}
    try:
        for name in candidates:
            total, error = 0.0, 0.0
            best = min(seconds.values(), default=float("inf"))
            streams = candidate_streams(name)
            with _candidate(model, name, train), frame_streams(streams):
                for index, item in enumerate(workload.items):
                    run = item_runner(model, item, workload, streams)
                    times = []
                    for _ in range(1 + repeats):
                        elapsed, out = _one_call(run, train, timer)
                        times.append(elapsed)
                        if total + item.count * min(times) > STOP_FACTOR * best:
                            break
                    ref = references.setdefault(index, out)
                    error = max(error, float((out - ref).norm() / ref.norm().clamp(min=1e-30)))
                    # the warm-up call counts only when it is the only one (stopped early)
                    total += item.count * (min(times[1:]) if len(times) > 1 else times[0])
                    if total > STOP_FACTOR * best:
                        stopped.append(name)
                        break
            seconds[name], errors[name] = total, error
    finally:
        for p, grad in zip(params, saved_grads):
            p.grad = grad
    return ProbeResult(seconds, errors, stopped)


def choose(result: ProbeResult, candidates: list[str]) -> str:
    """The fastest candidate within its error bound (ties: the earlier one); the first otherwise."""
    eligible = [c for c in candidates if c in result.seconds and result.errors[c] <= error_bound(c)]
    if not eligible:
        return candidates[0]
    return min(eligible, key=lambda c: (result.seconds[c], candidates.index(c)))


def _cache_parts(device: torch.device, workload: Workload, candidates: list[str], train: bool) -> dict:
    cpu_model, flags = cpu_model_and_flags()
    return {
        "version": PROBE_VERSION,
        "purpose": "train" if train else "inference",
        "device": device.type,
        "cpu_model": cpu_model,
        "cpu_flags": sorted(flags),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "candidates": candidates,
        "workload": workload.signature(),
    }


def probe(
    model: nn.Module,
    device: torch.device,
    workload: Workload,
    candidates: list[str],
    train: bool = False,
    timer: Callable[[], float] | None = None,
) -> ProbeResult:
    """`measure`, through the cache (a fake `timer` bypasses the cache: tests)."""
    key = probe_cache.cache_key(_cache_parts(device, workload, candidates, train))
    if timer is None:
        entry = probe_cache.load_entry(key)
        try:
            if entry is not None and set(entry["seconds"]) == set(candidates):
                seconds = {k: float(v) for k, v in entry["seconds"].items()}
                errors = {k: float(entry["errors"][k]) for k in candidates}
                return ProbeResult(seconds, errors, list(entry.get("stopped", [])), str(entry.get("at")))
        except (KeyError, TypeError, ValueError):
            pass  # a damaged entry: measure again
    result = measure(model, workload, candidates, train=train, timer=timer or time.perf_counter)
    if timer is None:
        at = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        probe_cache.store_entry(key, {**result.to_json(), "at": at, "load_average": os.getloadavg()})
    return result


def describe(
    result: ProbeResult, candidates: list[str], chosen: str, requested: str, workload: Workload | None = None
) -> str:
    parts = []
    for name in candidates:
        sign = "≥ " if name in result.stopped else ""
        bound = error_bound(name)
        mark = (
            "" if result.errors[name] <= bound else f", error {result.errors[name]:.1e} > bound {bound:.0e}"
        )
        parts.append(f"{label(name)} {sign}{result.seconds[name]:.3f} s{mark}")
    where = f"cached {result.cached_at}" if result.cached_at else "measured now"
    if workload is not None:
        where += f", {workload.batch} frames of {workload.grid[0]}x{workload.grid[1]} patches"
    return f"precision {requested} -> {label(chosen)}: probe ({where}) " + ", ".join(parts)


PROBE_BATCH = 8  # frames per call of the inference probe (the default render chunk), any run


def default_workload(model: nn.Module, train: bool) -> Workload:
    """The model's blocks at its own resolution: `PROBE_BATCH` frames per call (inference), 2
    (training)."""
    patch = int(getattr(model, "patch_size", 16))
    side = int(getattr(model, "default_resolution", 14 * patch))
    return model_workload(model, default_grid(side, patch), 2 if train else PROBE_BATCH)


def resolve_precision(
    requested: str,
    device: torch.device,
    model: nn.Module | None = None,
    workload: Workload | None = None,
    train: bool = False,
    timer: Callable[[], float] | None = None,
) -> Precision:
    """The precision of a run of `model` on `device`; see the module doc.

    Without a `model` (or with one that has no linears) nothing can be measured: `auto` on CPU
    then means fp32. `bf16` where it does not run falls back to fp32 with a warning.
    """
    if requested not in REQUESTS or (train and requested == "int8"):
        allowed = ", ".join(repr(r) for r in (REQUESTS[:3] if train else REQUESTS))
        raise UserError(f"precision {requested!r}; allowed values: {allowed}")
    if requested == "int8" and device.type != "cpu":
        raise UserError(f"precision 'int8' is a CPU inference precision; this run is on {device}")
    if requested == "bf16" or (requested == "auto" and train and device.type != "cpu"):
        if probe_bf16(device):
            return _from_name("bf16", device)
        if requested == "bf16":
            warnings.warn(f"bf16 autocast is not supported on {device}; running in fp32", stacklevel=2)
        return _from_name("fp32", device)
    if requested == "int8" and not int8_supported():
        warnings.warn("int8 linears do not run with this torch build; running in fp32", stacklevel=2)
        return _from_name("fp32", device)
    if requested == "int8" or device.type != "cpu":
        return _from_name(requested if requested == "int8" else "fp32", device)
    candidates = cpu_candidates(requested, train)
    if model is not None and workload is None:
        workload = default_workload(model, train)
    if workload is not None and not train:  # one probe per resolution bucket, any frame count
        workload = bucketed(workload, PROBE_BATCH)
    if len(candidates) == 1 or model is None or not workload.items:
        precision = _from_name(candidates[0], device)
        precision.notes.append(f"precision {requested} -> {label(candidates[0])} (nothing to compare)")
        return precision
    result = probe(model, device, workload, candidates, train=train, timer=timer)
    chosen = choose(result, candidates)
    precision = _from_name(chosen, device)
    precision.seconds = dict(result.seconds)
    precision.notes.append(describe(result, candidates, chosen, requested, workload))
    return precision
