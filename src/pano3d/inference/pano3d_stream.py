"""The stream segmenter of Pano3D runners: Mask2Former's inference chunk by chunk.

The class of every query comes from the keyframe pass, so chunks are segmented on their own
(`inference.postprocess.segment_queries` with the keyframe class logits; the panoptic filters run
on the chunk's masks). Instance ids come from query identities, not from per-chunk segment
numbering, so they agree across chunks: a pixel won by thing query k gets id k + 1; pixels of a
stuff class c (all stuff queries of c merged, as in Mask2Former) get id K + 1 + c.
"""

from __future__ import annotations

import numpy as np
import torch

from pano3d.export.stream_outputs import StreamFrame, StreamInstance
from pano3d.inference.postprocess import PostprocessConfig, SegmentationResult, segment_queries


def query_instance_ids(result: SegmentationResult, num_queries: int) -> np.ndarray:
    """Per-chunk segment ids -> query-based ids (thing query k: k + 1; stuff class c: K + 1 + c)."""
    lookup = np.zeros(len(result.segments) + 1, np.int32)
    for segment in result.segments:
        lookup[segment.id] = segment_key(segment, num_queries)
    return lookup[result.instance]


def segment_key(segment, num_queries: int) -> int:
    return segment.query_indices[0] + 1 if segment.is_thing else num_queries + 1 + segment.class_id


class Pano3DStreamSegmenter:
    """Chunk-local segmentation (module doc); no pass over the frame files."""

    instance_rule = "thing query k -> k + 1; stuff class c -> num_queries + 1 + c; 0 none"

    def __init__(
        self,
        class_logits: torch.Tensor,
        class_names: list[str],
        is_thing: np.ndarray,
        config: PostprocessConfig,
    ) -> None:
        self.class_logits = class_logits.cpu()
        self.num_queries = self.class_logits.shape[0]
        self.class_names, self.is_thing, self.config = class_names, is_thing, config
        self._instances: dict[int, StreamInstance] = {}

    def chunk(self, mask_logits: torch.Tensor, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """mask_logits (K, n, h, w) -> semantic, instance (n, H, W) int32."""
        result = segment_queries(
            self.class_logits, mask_logits.float().cpu(), size, self.class_names, self.is_thing, self.config
        )
        for segment in result.segments:
            key = segment_key(segment, self.num_queries)
            entry = self._instances.setdefault(
                key,
                StreamInstance(
                    id=key, class_id=segment.class_id, class_name=segment.class_name,
                    is_thing=segment.is_thing, score=0.0,
                    query_indices=[key - 1] if segment.is_thing else [],
                ),
            )  # fmt: skip
            entry.score = max(entry.score, float(segment.score))
        return result.semantic, query_instance_ids(result, self.num_queries)

    def end_stream(self) -> None:
        pass

    def needs_pass(self) -> bool:
        return False

    def observe(self, mask_logits: np.ndarray, size: tuple[int, int]) -> None:
        raise RuntimeError("Pano3D's stream segmentation needs no pass over the frame files")

    def end_pass(self) -> None:
        raise RuntimeError("Pano3D's stream segmentation needs no pass over the frame files")

    def labels(self, frame: StreamFrame, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        return frame.semantic, frame.instance

    def instances(self) -> list[StreamInstance]:
        return [self._instances[k] for k in sorted(self._instances)]
