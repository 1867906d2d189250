import json

from pano3d.train.logging import RunLogger, read_log


def test_jsonl_records_and_torn_line(tmp_path):
    logger = RunLogger(tmp_path, enabled=True, total_steps=10, tensorboard=True, progress=False)
    logger.log("train", 1, {"loss": 0.5, "bad": float("nan")})
    logger.log("eval", 2, {"mse": 0.25})
    logger.close()
    with open(tmp_path / "log.jsonl", "a") as f:
        f.write('{"kind": "train", "st')  # a kill in the middle of a write
    records = read_log(tmp_path / "log.jsonl")
    assert [(r["kind"], r["step"]) for r in records] == [("train", 1), ("eval", 2)]
    assert records[0]["loss"] == 0.5 and records[0]["bad"] == "nan"


def test_resume_drops_records_after_the_checkpoint(tmp_path):
    lines = [{"kind": "train", "step": s} for s in (5, 10, 15)]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    logger = RunLogger(tmp_path, enabled=True, total_steps=20, start_step=10, progress=False)
    logger.log("train", 15, {"loss": 1.0})
    logger.close()
    assert [r["step"] for r in read_log(tmp_path / "log.jsonl")] == [5, 10, 15]
    assert read_log(tmp_path / "log.jsonl")[-1]["loss"] == 1.0


def test_disabled_logger_writes_nothing(tmp_path):
    logger = RunLogger(tmp_path / "r", enabled=False, total_steps=3)
    logger.log("train", 1, {"loss": 1.0})
    logger.progress(1, 1.0)
    logger.close()
    assert not (tmp_path / "r").exists()


def test_tensorboard_scalars_when_available(tmp_path, monkeypatch):
    import sys
    import types

    calls = []

    class FakeWriter:
        def __init__(self, log_dir, purge_step):
            calls.append(("init", log_dir, purge_step))

        def add_scalar(self, tag, value, step):
            calls.append((tag, value, step))

        def close(self):
            calls.append(("close",))

    fake_module = types.SimpleNamespace(SummaryWriter=FakeWriter)
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", fake_module)
    logger = RunLogger(tmp_path, enabled=True, total_steps=5, start_step=2, progress=False)
    assert logger.has_tensorboard
    logger.log("train", 3, {"loss": 0.5, "event": "text is not a scalar"})
    logger.close()
    assert calls == [("init", str(tmp_path / "tensorboard"), 2), ("train/loss", 0.5, 3), ("close",)]
