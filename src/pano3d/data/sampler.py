"""Sequence sampler of the paper (appendix "Dataset"): keep every k-th frame, pick a random start
view and a random stride s in [min_stride, max_stride], take `num_frames` frames
{v_start, v_start + s, v_start + 2s, ...}.

Curriculum (not in the paper): with `stride_ramp_items` > 0 the largest stride grows linearly
from `min_stride` at item 0 to `max_stride` at item `stride_ramp_items`, so training starts on
small baselines and widens them. The item index is the global training position for the rolling
pool (`PoolDataset`), the index within the epoch for `SequenceDataset`.

Randomness comes only from (seed, epoch, index), so a sequence can be re-drawn exactly after a
restart and workers of a DataLoader need no shared state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pano3d.errors import UserError


@dataclass
class SequenceSamplerConfig:
    num_frames: int = 15
    subsample: int = 1  # keep every k-th frame first (the paper uses 20 on ScanNet; 1 for synthetic scenes)
    min_stride: int = 1
    max_stride: int = 4
    seed: int = 0
    stride_ramp_items: int = 0  # curriculum: max stride min_stride -> max_stride over these items (0: off)

    def max_stride_at(self, index: int) -> int:
        """The largest stride item `index` may draw (the curriculum of the module doc)."""
        if self.stride_ramp_items <= 0 or index >= self.stride_ramp_items:
            return self.max_stride
        span = self.max_stride - self.min_stride
        return self.min_stride + int(span * max(0, index) / self.stride_ramp_items)


def sampler_rng(seed: int, epoch: int, index: int, stream: int = 0, salt: int = 0) -> np.random.Generator:
    """Independent generator per (seed, epoch, index, stream[, salt]); salt 0 is the original stream."""
    entropy = [int(seed), int(epoch), int(index), int(stream)]
    return np.random.default_rng(entropy + [int(salt)] if salt else entropy)


def sample_sequence(
    frame_ids: Sequence[int], cfg: SequenceSamplerConfig, epoch: int, index: int, scene: str = "scene"
) -> list[int]:
    """Frame ids of one training sequence drawn from the available `frame_ids` (in temporal order).

    If the drawn stride does not fit, the largest stride that fits is used; a scene with fewer than
    `num_frames` frames after subsampling raises `UserError`.
    """
    if (
        cfg.num_frames < 1
        or cfg.subsample < 1
        or not 1 <= cfg.min_stride <= cfg.max_stride
        or cfg.stride_ramp_items < 0
    ):
        raise UserError(
            "sampler config: need num_frames >= 1, subsample >= 1, 1 <= min_stride <= max_stride, "
            f"stride_ramp_items >= 0; got {cfg}"
        )
    pool = list(frame_ids)[:: cfg.subsample]
    if len(pool) < cfg.num_frames:
        raise UserError(
            f"{scene}: {len(pool)} frames after keeping every {cfg.subsample}-th, but sequences need "
            f"{cfg.num_frames}; lower sampler num_frames / subsample or generate longer scenes (--frames)"
        )
    rng = sampler_rng(cfg.seed, epoch, index)
    stride = int(rng.integers(cfg.min_stride, cfg.max_stride_at(index) + 1))
    if cfg.num_frames > 1:
        stride = min(stride, (len(pool) - 1) // (cfg.num_frames - 1))
    span = (cfg.num_frames - 1) * stride
    start = int(rng.integers(0, len(pool) - span))
    return [pool[start + i * stride] for i in range(cfg.num_frames)]
