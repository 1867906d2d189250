"""Frame sources for `predict --stream` that never hold the whole input: a video decoded lazily.

`VideoFrames` is re-iterable (each iteration decodes the file again); `len()` decodes it once to
count the kept frames, and `frames_at(indices)` decodes it once more to pick the keyframes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from pano3d.inference.inputs import VideoStoppedError, iter_video


class VideoFrames:
    """The kept frames of one video as (name, (H, W, 3) uint8), decoded on demand."""

    def __init__(
        self, path: str | Path, every: int = 1, fps: float | None = None, max_frames: int | None = None
    ) -> None:
        self.path = Path(path)
        self.every, self.fps, self.max_frames = every, fps, max_frames
        self._count: int | None = None
        self.notes: list[str] = []

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        count = 0
        try:
            for item in iter_video(self.path, self.every, self.fps, self.max_frames):
                if self._count is not None and count >= self._count:
                    return  # the same frames in every pass, even if a later pass could decode more
                count += 1
                yield item
        except VideoStoppedError as exc:
            self.notes.append(f"{self.path.name}: decoding stopped early ({exc}); kept {count} frames")

    def __len__(self) -> int:
        if self._count is None:
            self._count = sum(1 for _ in self)
        return self._count

    def frames_at(self, indices: list[int]) -> list[tuple[str, np.ndarray]]:
        """The frames at these positions (one decoding pass)."""
        wanted = set(indices)
        return [item for i, item in enumerate(self) if i in wanted]
