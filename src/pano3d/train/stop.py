"""Graceful stop on SIGTERM / SIGINT: finish the current step, write a checkpoint, exit.

Clusters send SIGTERM before pre-empting a job (torchrun forwards it to every worker); Ctrl-C sends
SIGINT. The first signal only sets a flag that the trainer checks after each step (all ranks agree
through an all-reduce, so they stop at the same step); a second SIGINT interrupts at once.
"""

from __future__ import annotations

import signal
import threading

from pano3d.errors import UserError


class TrainingStopped(UserError):
    """Raised after the stop checkpoint is written; `step` is where training stopped."""

    def __init__(self, step: int, signal_name: str) -> None:
        super().__init__(
            f"stopped by {signal_name} at step {step}; a checkpoint was written, continue with --resume"
        )
        self.step = step
        self.signal_name = signal_name


class StopRequest:
    """Context manager installing the handlers (main thread only; elsewhere it never triggers)."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, object] = {}

    @property
    def requested(self) -> bool:
        return self.signal_name is not None

    def _handle(self, signum: int, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
