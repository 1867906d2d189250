import contextlib
import json
import random

import pytest
import torch
from torch import nn

from pano3d.errors import UserError
from pano3d.layers.blas_linear import BlasLinear, blas_linear_supported
from pano3d.layers.onednn_linear import OneDNNLinear, onednn_linear_supported
from pano3d.layers.rope2d import RoPE2D
from pano3d.layers.transformer_block import TransformerBlock
from pano3d.runtime import precision as precision_module
from pano3d.runtime.linear_modes import int8_supported
from pano3d.runtime.precision import (
    ProbeResult,
    choose,
    cpu_candidates,
    error_bound,
    measure,
    probe_bf16,
    resolve_precision,
)
from pano3d.runtime.streams import configured_streams
from pano3d.runtime.workload import bucketed, model_workload

CPU = torch.device("cpu")


class TinyModel(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        rope = RoPE2D()
        self.blocks = nn.ModuleList(TransformerBlock(32, 2, rope=rope) for _ in range(3))
        self.head = nn.Linear(32, 512)
        self.tiny = nn.Linear(4, 4)  # < 2 % of the weights: left out of the probe


def _running_kernel(model: nn.Module) -> str:
    if any(type(m).__name__ == "Linear" and "quantized" in type(m).__module__ for m in model.modules()):
        return "int8"
    if torch.is_autocast_enabled("cpu"):
        return "bf16"
    if any(type(m) is BlasLinear for m in model.modules()):
        return "fp32+numpy"
    return "fp32+onednn" if any(type(m) is OneDNNLinear for m in model.modules()) else "fp32"


def _running_candidate(model: nn.Module) -> str:
    """Which candidate the probe is running now, read from the model's state and the stream setting."""
    return _running_kernel(model) + ("+streams" if configured_streams() > 1 else "")


ALL_CANDIDATES = ["fp32", "fp32+onednn", "fp32+numpy", "int8", "bf16"]
ALL_CANDIDATES += [c + "+streams" for c in ALL_CANDIDATES]


class FakeTimer:
    """A clock that advances by `cost[candidate]` per timed call (the call ends at the 2nd read)."""

    def __init__(self, model: nn.Module, cost: dict[str, float]) -> None:
        self.model, self.cost, self.now, self.reads = model, cost, 0.0, 0

    def __call__(self) -> float:
        self.reads += 1
        if self.reads % 2 == 0:
            self.now += self.cost[_running_candidate(self.model)]
        return self.now


def _all_candidates(monkeypatch) -> None:
    """Offer every candidate whatever this CPU supports (the fake timer decides what is fast)."""
    monkeypatch.setattr(
        precision_module,
        "cpu_candidates",
        lambda requested, train: ALL_CANDIDATES if requested == "auto" else ["fp32"],
    )


@pytest.mark.parametrize("seed", range(12))
def test_the_probe_never_picks_a_candidate_it_measured_slower(seed, monkeypatch):
    if not (onednn_linear_supported() and blas_linear_supported() and int8_supported() and probe_bf16(CPU)):
        pytest.skip("needs oneDNN and numpy-BLAS linears, int8 and bf16 autocast on this CPU")
    _all_candidates(monkeypatch)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)  # "+streams" = 2 streams, also at 1 thread
    monkeypatch.setattr(precision_module, "PROBE_BATCH", 2)  # a small probe keeps the 12 seeds quick
    rng = random.Random(seed)
    model = TinyModel().eval()
    cost = {c: rng.choice([0.5, 1.0, 2.0, 4.0, 8.0]) + rng.random() * 0.1 for c in ALL_CANDIDATES}
    timer = FakeTimer(model, cost)
    chosen = resolve_precision(
        "auto", CPU, model=model, workload=model_workload(model, (4, 4), 2), timer=timer
    )
    seconds = chosen.seconds
    picked = {"fp32": "fp32", "bf16": "bf16", "int8": "int8"}[chosen.name]
    if chosen.name == "fp32" and chosen.linears != "mkl":
        picked = f"fp32+{chosen.linears}"
    if chosen.streams > 1:
        picked += "+streams"
    # nothing within its bound measured faster than the pick
    probed = bucketed(model_workload(model, (4, 4), 2), precision_module.PROBE_BATCH)  # what the probe ran
    errors = measure(model, probed, list(cost), timer=FakeTimer(model, cost)).errors
    for name, value in seconds.items():
        if errors[name] <= error_bound(name):
            assert seconds[picked] <= value, (picked, name, seconds)
    assert min(cost, key=lambda c: cost[c] if errors[c] <= error_bound(c) else 1e9) == picked
    assert "probe" in chosen.notes[0] and f"{seconds[picked]:.3f} s" in chosen.notes[0]


def test_probe_times_every_item_weighted_by_count():
    model = TinyModel().eval()
    workload = model_workload(model, (4, 4), 2)
    assert [(i.kind, i.count) for i in workload.items] == [("block", 3), ("linear", 1)]
    result = measure(model, workload, ["fp32"], timer=FakeTimer(model, {"fp32": 1.0}), repeats=2)
    assert result.seconds == {"fp32": pytest.approx(4.0)}  # 3 blocks + 1 linear, 1 s per call
    assert result.errors == {"fp32": 0.0}


def test_a_slow_candidate_is_stopped_early_and_never_chosen():
    model = TinyModel().eval()
    workload = model_workload(model, (4, 4), 2)
    candidates = ["fp32", "fp32+onednn"] if onednn_linear_supported() else ["fp32"]
    if len(candidates) == 1:
        pytest.skip("oneDNN linears unavailable")
    timer = FakeTimer(model, {"fp32": 1.0, "fp32+onednn": 50.0})
    result = measure(model, workload, candidates, timer=timer)
    assert result.stopped == ["fp32+onednn"] and result.seconds["fp32+onednn"] > result.seconds["fp32"]
    assert choose(result, candidates) == "fp32"


def test_choice_respects_error_bounds():
    result = ProbeResult({"fp32": 2.0, "int8": 1.0, "bf16": 1.5}, {"fp32": 0.0, "int8": 0.5, "bf16": 1e-3})
    assert choose(result, ["fp32", "int8", "bf16"]) == "bf16"  # int8 is faster but out of bound
    result.errors["bf16"] = 0.5
    assert choose(result, ["fp32", "int8", "bf16"]) == "fp32"


def test_fp32_kernels_and_int8_are_close_to_the_reference():
    model = TinyModel().eval()
    workload = model_workload(model, (4, 4), 2)
    candidates = cpu_candidates("auto", train=False) + (["int8", "int8+streams"] if int8_supported() else [])
    result = measure(model, workload, candidates)
    assert result.errors["fp32"] == 0.0
    for kernel in ("fp32+onednn", "fp32+numpy", "fp32+streams", "fp32+numpy+streams"):
        if kernel in result.errors:
            assert result.errors[kernel] <= 1e-5
    for name in ("int8", "int8+streams"):
        if name in result.errors:
            assert 0 < result.errors[name] <= 0.1


def test_frame_stream_variants_only_with_several_threads(monkeypatch):
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
    assert not any(c.endswith("+streams") for c in cpu_candidates("auto", train=False))
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    names = cpu_candidates("fp32", train=False)
    assert "fp32+streams" in names and names[0] == "fp32"  # the unsplit reference stays first
    assert cpu_candidates("auto", train=True) in (["fp32"], ["fp32", "bf16"])  # training: never
    model = TinyModel().eval()
    cost = {c: (1.0 if c == "fp32+streams" else 2.0) for c in ALL_CANDIDATES}
    chosen = resolve_precision(
        "fp32", CPU, model=model, workload=model_workload(model, (4, 4), 2), timer=FakeTimer(model, cost)
    )
    assert (chosen.name, chosen.linears, chosen.streams) == ("fp32", "mkl", 2)
    assert "2 frame streams" in chosen.notes[0]
    with chosen.applied(model):
        assert configured_streams() == 2
    assert configured_streams() == 1


def test_probe_leaves_the_model_unchanged():
    model = TinyModel().eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    resolve_precision("auto", CPU, model=model, workload=model_workload(model, (4, 4), 2))
    after = model.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    assert all(type(m) in (nn.Linear, OneDNNLinear) for m in model.modules() if "Linear" in type(m).__name__)


def test_training_probe_compares_fp32_and_bf16_with_gradients(monkeypatch):
    if not probe_bf16(CPU):
        pytest.skip("no bf16 autocast on this CPU")
    model = TinyModel()
    timer = FakeTimer(model, {"fp32": 1.0, "bf16": 3.0})
    chosen = resolve_precision("auto", CPU, model=model, train=True, timer=timer)
    assert chosen.name == "fp32" and set(chosen.seconds) == {"fp32", "bf16"}
    assert all(p.grad is None for p in model.parameters())  # the probe's gradients are dropped
    chosen = resolve_precision(
        "auto", CPU, model=model, train=True, timer=FakeTimer(model, {"fp32": 3.0, "bf16": 1.0})
    )
    assert chosen.name == "bf16"


def test_explicit_requests():
    assert resolve_precision("fp32", CPU).dtype is None
    assert isinstance(resolve_precision("fp32", CPU).autocast(), contextlib.nullcontext)
    if int8_supported():
        assert resolve_precision("int8", CPU).linears == "int8"
    assert resolve_precision("auto", CPU).name == "fp32"  # nothing to measure without a model
    with pytest.raises(UserError, match="CPU inference"):
        resolve_precision("int8", torch.device("cuda"))
    with pytest.raises(UserError, match="allowed values"):
        resolve_precision("int8", CPU, train=True)
    with pytest.raises(UserError, match="allowed values"):
        resolve_precision("fp16", CPU)


def test_bf16_probe_failure_falls_back_to_fp32(monkeypatch):
    def broken_autocast(*args, **kwargs):
        raise RuntimeError("no bf16 kernels here")

    monkeypatch.setattr(precision_module.torch, "autocast", broken_autocast)
    assert probe_bf16(CPU) is False
    with pytest.warns(UserWarning, match="not supported"):
        assert resolve_precision("bf16", CPU).name == "fp32"


def test_bf16_probe_rejects_wrong_dtype(monkeypatch):
    monkeypatch.setattr(precision_module.torch, "autocast", lambda *a, **k: contextlib.nullcontext())
    assert probe_bf16(CPU) is False


def test_cuda_auto_is_fp32_for_inference_and_follows_is_bf16_supported_for_training(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert probe_bf16(torch.device("cuda")) is False
    assert resolve_precision("auto", torch.device("cuda"), train=True).name == "fp32"
    monkeypatch.setattr(precision_module, "probe_bf16", lambda device: True)
    assert resolve_precision("auto", torch.device("cuda"), train=True).name == "bf16"
    assert resolve_precision("auto", torch.device("cuda")).name == "fp32"  # inference: never silently


def test_auto_inference_chooses_only_output_preserving_fp32_kernels(monkeypatch):
    """`auto` = `fp32`: even where the probe would time int8 or bf16 fastest, they are opt-in."""
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    names = cpu_candidates("auto", train=False)
    assert names == cpu_candidates("fp32", train=False)
    assert all(name.startswith("fp32") for name in names)
    model = TinyModel().eval()
    fast = ("int8", "bf16")
    cost = {c: (0.1 if c.startswith(fast) else 1.0 + ALL_CANDIDATES.index(c)) for c in ALL_CANDIDATES}
    chosen = resolve_precision(
        "auto", CPU, model=model, workload=model_workload(model, (4, 4), 2), timer=FakeTimer(model, cost)
    )
    assert (chosen.name, chosen.linears, chosen.dtype) == ("fp32", "mkl", None)
    assert set(chosen.seconds) == set(names) and "int8" not in chosen.notes[0]


def test_auto_is_one_choice_per_resolution_bucket_whatever_the_frame_count(monkeypatch):
    """5 frames or 30, 9x16 or 10x10 patches: one probed workload, hence one choice and one cache key."""
    seen = []
    real = precision_module.probe
    monkeypatch.setattr(
        precision_module, "probe", lambda m, d, w, *a, **k: seen.append(w) or real(m, d, w, *a, **k)
    )
    monkeypatch.setattr(precision_module, "PROBE_BATCH", 2)  # small shapes keep the test quick
    model = TinyModel().eval()
    cost = {c: 1.0 + ALL_CANDIDATES.index(c) for c in ALL_CANDIDATES}
    chosen = set()
    for grid, batch in (((3, 5), 5), ((3, 5), 8), ((4, 4), 30), ((2, 7), 1)):  # one bucket: 4x4
        workload = model_workload(model, grid, batch)
        result = resolve_precision("auto", CPU, model=model, workload=workload, timer=FakeTimer(model, cost))
        chosen.add((result.linears, result.streams))
    assert len({json.dumps(w.signature()) for w in seen}) == 1 and len(chosen) == 1
    assert seen[0].batch == 2 and seen[0].grid == (4, 4)
    other = model_workload(model, (8, 8), 5)  # a clearly larger resolution is a different bucket
    resolve_precision("auto", CPU, model=model, workload=other, timer=FakeTimer(model, cost))
    assert seen[-1].grid == (8, 8)


def test_resolution_buckets():
    """Half-octave buckets: 256x144 and 160x160 at patch 16 share one, 224x224 is the next."""
    from pano3d.runtime.workload import bucket_side

    assert bucket_side((9, 16)) == bucket_side((10, 10)) == bucket_side((12, 12)) == 11
    assert bucket_side((14, 14)) == bucket_side((16, 16)) == 16
    assert [bucket_side((s, s)) for s in (1, 8, 23, 32, 45)] == [1, 8, 23, 32, 45]


def test_int8_without_a_quantized_engine_falls_back_to_fp32(monkeypatch):
    monkeypatch.setattr(precision_module, "int8_supported", lambda: False)
    with pytest.warns(UserWarning, match="int8"):
        assert resolve_precision("int8", CPU).name == "fp32"
    assert "int8" not in cpu_candidates("auto", train=False)
