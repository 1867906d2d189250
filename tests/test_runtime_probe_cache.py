import json

import pytest
import torch
from torch import nn

from pano3d.runtime import precision as precision_module
from pano3d.runtime import probe_cache
from pano3d.runtime.workload import model_workload


@pytest.fixture
def cache_file(tmp_path, monkeypatch):
    path = tmp_path / "cache" / "probe.json"
    monkeypatch.setenv(probe_cache.ENV, str(path))
    return path


def test_store_and_load_round_trip(cache_file):
    key = probe_cache.cache_key({"cpu": ["avx2"], "torch": "2.13"})
    assert probe_cache.load_entry(key) is None
    assert probe_cache.store_entry(key, {"seconds": {"fp32": 1.0}})
    assert probe_cache.load_entry(key) == {"seconds": {"fp32": 1.0}}
    assert not list(cache_file.parent.glob("*.tmp"))  # written through a renamed temp file


def test_key_depends_on_every_part():
    base = {"cpu_flags": ["avx2", "fma"], "torch": "2.13.0", "workload": {"batch": 8}}
    key = probe_cache.cache_key(base)
    assert key == probe_cache.cache_key(dict(reversed(list(base.items()))))  # order-free
    for change in ({"cpu_flags": ["avx2"]}, {"torch": "2.14.0"}, {"workload": {"batch": 4}}):
        assert probe_cache.cache_key({**base, **change}) != key


@pytest.mark.parametrize("content", [b"{not json", b"[1, 2]", b"\xff\xfe", b'{"k": 3}'])
def test_corrupt_cache_is_treated_as_empty_and_rewritten(cache_file, content):
    cache_file.parent.mkdir(parents=True)
    cache_file.write_bytes(content)
    assert probe_cache.load_entry("k") is None
    assert probe_cache.store_entry("k", {"seconds": {}})
    assert probe_cache.load_entry("k") == {"seconds": {}}


def test_unwritable_cache_is_skipped(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv(probe_cache.ENV, str(blocker / "sub" / "probe.json"))  # parent is a file
    assert probe_cache.store_entry("k", {}) is False
    assert probe_cache.load_entry("k") is None


def test_off_and_default_locations(monkeypatch, tmp_path):
    monkeypatch.setenv(probe_cache.ENV, "off")
    assert probe_cache.cache_path() is None and probe_cache.store_entry("k", {}) is False
    monkeypatch.delenv(probe_cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert probe_cache.cache_path() == tmp_path / "pano3d" / "precision_probe.json"


def test_the_entry_count_is_bounded(cache_file, monkeypatch):
    monkeypatch.setattr(probe_cache, "MAX_ENTRIES", 3)
    for i in range(5):
        probe_cache.store_entry(f"k{i}", {"i": i})
    assert [probe_cache.load_entry(f"k{i}") for i in range(5)] == [None, None, {"i": 2}, {"i": 3}, {"i": 4}]


def test_resolve_measures_once_then_reads_the_cache(cache_file, monkeypatch):
    model = nn.Sequential(nn.Linear(16, 16)).eval()
    workload = model_workload(model, (2, 2), 2)
    calls = []
    real = precision_module.measure
    monkeypatch.setattr(precision_module, "measure", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(precision_module, "cpu_candidates", lambda requested, train: ["fp32", "fp32+onednn"])
    first = precision_module.resolve_precision("auto", torch.device("cpu"), model=model, workload=workload)
    second = precision_module.resolve_precision("auto", torch.device("cpu"), model=model, workload=workload)
    assert len(calls) == 1 and "measured now" in first.notes[0] and "cached" in second.notes[0]
    assert first.seconds == second.seconds and first.linears == second.linears
    cache_file.write_text('{"damaged": ')  # a corrupt cache: measured again, no error
    precision_module.resolve_precision("auto", torch.device("cpu"), model=model, workload=workload)
    assert len(calls) == 2


def test_a_new_frame_count_reads_the_cache(cache_file, monkeypatch):
    """The probe runs once per model and resolution bucket, not once per number of frames."""
    model = nn.Sequential(nn.Linear(16, 16)).eval()
    calls = []
    real = precision_module.measure
    monkeypatch.setattr(precision_module, "measure", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(precision_module, "cpu_candidates", lambda requested, train: ["fp32", "fp32+onednn"])
    for frames in (5, 8, 12, 30):
        workload = model_workload(model, (9, 16), frames)
        precision_module.resolve_precision("auto", torch.device("cpu"), model=model, workload=workload)
    assert len(calls) == 1 and len(json.loads(cache_file.read_text())) == 1
