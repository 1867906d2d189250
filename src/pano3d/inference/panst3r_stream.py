"""PanSt3R's official standard post-processing (`panst3r.postprocess.panoptic_standard`) over a
stream, pass by pass, with the same result as on the whole sequence held in memory.

The official iteration (v1: 1, v2: 2 iterations) decides per query from sums over ALL views: the
area a query wins (probability >= mask_threshold) and its probability >= 0.5 area. A view's
winners depend only on that view's masks and the scores of the queries still in the race, so:
- iteration i is one pass over the views (`observe` each view, then `end_pass`): the first pass
  runs while the stream renders, the others read the frame files back;
- the labels of a view are its winners among the queries of the last race, numbered by that
  race's selection (`labels`, in the finishing pass).
QUBO couples every pixel of every view at once; it does not stream (`UserError`).
"""

from __future__ import annotations

import numpy as np
import torch

from pano3d.errors import UserError
from pano3d.export.stream_outputs import StreamFrame, StreamInstance
from pano3d.panst3r.postprocess import STANDARD, _winners

VOID_CONFIDENCE = 0.1


class StreamedStandard:
    """`panoptic_standard` (sigmoid label mode, no temperature) as passes over views."""

    def __init__(self, logits: torch.Tensor, method: str, cls_threshold: float = 0.1, **overrides) -> None:
        """logits (Q, C) sigmoid class logits; overrides: mask_threshold, overlap_threshold, niters."""
        if method not in STANDARD:
            raise UserError(
                f"--stream with PanSt3R's {method!r} post-processing is not possible (it couples every "
                "pixel of every frame at once); run 'pano3d predict' without --stream"
            )
        settings = {**STANDARD[method], **overrides}
        self.mask_threshold = settings["mask_threshold"]
        self.overlap_threshold = settings["overlap_threshold"]
        self.niters = settings["niters"]
        self.scores, self.labels = logits.float().sigmoid().max(-1)
        self.current = torch.arange(len(self.scores))[self.scores > cls_threshold]
        self.iteration = 0
        self.race: torch.Tensor | None = None  # the queries of the last race
        self.ids: torch.Tensor | None = None  # their segment ids (0: not selected)
        self.segments: list[dict] = []
        self._start_pass()

    @property
    def racing(self) -> bool:
        """Whether another pass is needed (official: stop after niters or an empty race)."""
        return self.iteration < self.niters and len(self.current) > 0

    def _start_pass(self) -> None:
        self._area = torch.zeros(len(self.current), dtype=torch.int64)
        self._large = torch.zeros(len(self.current), dtype=torch.int64)

    def observe(self, masks: torch.Tensor, size: tuple[int, int]) -> None:
        """One view's mask logits (Q, h, w) (native layout) in the current pass."""
        if not self.racing:
            return
        race = _winners(self.scores[self.current], [masks[self.current]], [size])
        painted = race.won[0] >= self.mask_threshold
        self._area += torch.bincount(race.winner[0][painted], minlength=len(self.current))
        self._large += race.large

    def end_pass(self) -> None:
        if not self.racing:
            return
        area, large = self._area, self._large
        ratio = area.double() / large.clamp_min(1).double()
        chosen = (area > 0) & (large > 0) & ~(ratio < self.overlap_threshold)
        selected = chosen.nonzero()[:, 0]
        self.ids = torch.zeros(len(self.current), dtype=torch.int32)
        self.ids[selected] = torch.arange(1, len(selected) + 1, dtype=torch.int32)
        self.race = self.current
        self.segments = [
            {"id": i + 1, "query_id": int(self.current[k]), "category_id": int(self.labels[self.current[k]])}
            for i, k in enumerate(selected.tolist())
        ]
        self.current = self.current[selected]
        self.iteration += 1
        self._start_pass()

    def labels_of(self, masks: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
        """(H, W) int32 segment ids of one view after the last pass (0: void)."""
        if self.race is None or not self.segments:
            return np.zeros(size, np.int32)
        race = _winners(self.scores[self.race], [masks[self.race]], [size])
        labelled = self.ids[race.winner[0]]
        painted = (race.won[0] >= self.mask_threshold) & (labelled > 0)
        return torch.where(painted, labelled, 0).to(torch.int32).numpy()


class PanSt3RStreamSegmenter:
    """The stream segmenter of a PanSt3R runner (`StreamedStandard` over the frame files)."""

    instance_rule = "PanSt3R segment ids (official post-processing over the whole stream); 0 none"

    def __init__(self, logits: torch.Tensor, method: str, scores: np.ndarray, class_names: list[str]) -> None:
        self.standard = StreamedStandard(logits, method)
        self.query_scores = scores
        self.class_names = class_names

    def needs_pass(self) -> bool:
        """Whether another pass over the frame files is needed before the labels are known."""
        return self.standard.racing

    def chunk(self, mask_logits: torch.Tensor, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The first pass, while streaming; labels come in the finishing pass (void until then)."""
        masks = mask_logits.float().cpu()
        for view in range(masks.shape[1]):
            self.standard.observe(masks[:, view], size)
        n = masks.shape[1]
        return np.full((n, *size), -1, np.int32), np.zeros((n, *size), np.int32)

    def observe(self, mask_logits: np.ndarray, size: tuple[int, int]) -> None:
        self.standard.observe(torch.from_numpy(mask_logits).float(), size)

    def end_pass(self) -> None:
        self.standard.end_pass()

    def end_stream(self) -> None:
        """The first pass (the stream itself) is over."""
        self.standard.end_pass()

    def labels(self, frame: StreamFrame, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        instance = self.standard.labels_of(torch.from_numpy(frame.mask_logits).float(), size)
        lookup = np.full(len(self.standard.segments) + 1, -1, np.int32)
        for segment in self.standard.segments:
            lookup[segment["id"]] = segment["category_id"]
        return lookup[instance], instance

    def instances(self) -> list[StreamInstance]:
        return [
            StreamInstance(
                id=s["id"], class_id=s["category_id"], class_name=self.class_names[s["category_id"]],
                is_thing=True, query_indices=[s["query_id"]],
                score=float(self.query_scores[s["query_id"]]),
            )
            for s in self.standard.segments
        ]  # fmt: skip
