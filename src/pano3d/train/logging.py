"""Run logs on rank 0: `run_dir/log.jsonl`, TensorBoard (if installed) and a tqdm progress bar.

Each JSONL line is one record: `{"kind": "train" | "grad_norms" | "eval" | "info", "step": int,
"time": unix seconds, ...scalars}`. Appending keeps the log of a resumed run in one file; records
with a step above the resume step (written after the last checkpoint) are dropped on resume so
the file reads as one uninterrupted run.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from pano3d.utils.atomic import atomic_write_text

LOG_NAME = "log.jsonl"


def console(message: str) -> None:
    """One line on stderr from rank 0 (`RANK` unset = a single process): what the run is doing."""
    if int(os.environ.get("RANK", "0")) == 0:
        sys.stderr.write(f"pano3d train: {message}\n")
        sys.stderr.flush()


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # JSON has no NaN / inf
    return value


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a JSONL log (a torn last line from a kill is skipped)."""
    records = []
    path = Path(path)
    if not path.is_file():
        return records
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


class RunLogger:
    """Writes records only when `enabled` (rank 0); a no-op elsewhere."""

    def __init__(
        self, run_dir: Path, enabled: bool, total_steps: int, start_step: int = 0,
        tensorboard: bool = True, progress: bool = True,
    ) -> None:
        self.enabled = enabled
        self.path = Path(run_dir) / LOG_NAME
        self._file = None
        self._tb = None
        self._bar = None
        self._last_time = time.perf_counter()
        self._last_step = start_step
        if not enabled:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept = [r for r in read_log(self.path) if r.get("step", 0) <= start_step] if start_step else []
        atomic_write_text(self.path, "".join(json.dumps(r) + "\n" for r in kept))
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is an optional extra (`pip install pano3d[train]`)
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(log_dir=str(Path(run_dir) / "tensorboard"), purge_step=start_step)
        if progress:
            self._bar = tqdm(total=total_steps, initial=start_step, desc="train", dynamic_ncols=True)

    @property
    def has_tensorboard(self) -> bool:
        return self._tb is not None

    def log(self, kind: str, step: int, values: dict[str, Any]) -> None:
        if not self.enabled:
            return
        record = {"kind": kind, "step": step, "time": round(time.time(), 3)}
        record.update({k: _clean(v) for k, v in values.items()})
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tb is not None:
            for key, value in values.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    self._tb.add_scalar(f"{kind}/{key}", value, step)

    def steps_per_second(self, step: int) -> float:
        """Rate since the previous call (for the progress bar and the train records)."""
        now = time.perf_counter()
        rate = (step - self._last_step) / max(now - self._last_time, 1e-9)
        self._last_time, self._last_step = now, step
        return rate

    def progress(self, step: int, loss: float) -> None:
        """Advance the bar to `step`; tqdm shows steps/s (it/s), the postfix this rank's loss."""
        if self._bar is not None:
            self._bar.set_postfix(loss=f"{loss:.4g}", refresh=False)
            self._bar.update(step - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        if self._tb is not None:
            self._tb.close()
        if self._file is not None:
            self._file.close()
            self._file = None
