"""The memory decoder's views split over frame streams (`pano3d.runtime.streams`).

- Render: views never see each other (each attends to the memory only), so every stream runs the
  whole decoder on a consecutive range of views (`select_views`, `merge_renders`).
- Update: the views of one pass see each other through this pass's memory rows, so each layer is
  two steps, every stream working on its own views: (1) the memory rows of its views' layer
  inputs, (2) once all rows are in the memory, its views' block update against it
  (`ViewChunks.update_layer`). Each view's result is what the single call computes; only the
  row split of a GEMM may round differently (float32 ulps).
"""

from __future__ import annotations

import torch

from pano3d.backbones.online.decoder_io import DecoderGroup, DecoderOutput, concat_views
from pano3d.backbones.online.memory import Memory, MemoryAppend
from pano3d.runtime.streams import run_streams

ViewRange = list[tuple[int, DecoderGroup]]


def select_views(groups: list[DecoderGroup], views: slice) -> ViewRange:
    """The views `views` of the flat view order (group by group), as (group index, sub-group) pairs."""
    out, start = [], 0
    for g, group in enumerate(groups):
        n = group.tokens.shape[1]
        lo, hi = max(views.start, start) - start, min(views.stop, start + n) - start
        if hi > lo:
            desc = group.descriptors[:, lo:hi] if group.descriptors is not None else None
            out.append((g, DecoderGroup(group.tokens[:, lo:hi], group.pos[:, lo:hi], group.image_size, desc)))
        start += n
    return out


def merge_renders(
    outputs: list[DecoderOutput], parts: list[ViewRange], num_groups: int, memory: Memory
) -> DecoderOutput:
    """Render outputs of consecutive view ranges -> one output in the original group / view order."""
    raw: list[list[torch.Tensor]] = [[] for _ in range(num_groups)]
    features: list[list[list[torch.Tensor]]] = [[] for _ in range(num_groups)]
    for out, part in zip(outputs, parts):
        for k, (g, _) in enumerate(part):
            raw[g].append(out.raw[k])
            features[g].append(out.features[k])
    return DecoderOutput(
        memory,
        [torch.cat(r, dim=1) for r in raw],
        [[torch.cat(level, dim=1) for level in zip(*f)] for f in features],
    )


class ViewChunks:
    """Consecutive ranges of an update call's views, one per stream.

    groups: the call's groups; ranges: slices of the flat view order (`split_evenly`).
    """

    def __init__(self, groups: list[DecoderGroup], ranges: list[slice]) -> None:
        self.counts = [g.tokens.shape[1] for g in groups]
        self.parts = [[(g, sub.tokens.shape[1]) for g, sub in select_views(groups, r)] for r in ranges]
        tokens_per_view = [g.tokens.shape[2] for g in groups]
        bounds = [0]
        for part in self.parts:
            bounds.append(bounds[-1] + sum(n * tokens_per_view[g] for g, n in part))
        self.rows = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]

    def split(self, per_group: list[torch.Tensor], batch_size: int) -> list[list[torch.Tensor]]:
        """Per-group (B*n_g, ...) tensors -> per chunk, its views' (B*n, ...) tensors."""
        shaped = [x.reshape(batch_size, n, *x.shape[1:]) for x, n in zip(per_group, self.counts)]
        chunks, used = [], [0] * len(self.counts)
        for part in self.parts:
            chunk = []
            for g, n in part:
                view_slice = shaped[g][:, used[g] : used[g] + n]
                chunk.append(view_slice.reshape(batch_size * n, *view_slice.shape[2:]))
                used[g] += n
            chunks.append(chunk)
        return chunks

    def merge(self, chunks: list[list[torch.Tensor]], batch_size: int) -> list[torch.Tensor]:
        """The inverse of `split`."""
        pieces: list[list[torch.Tensor]] = [[] for _ in self.counts]
        for part, chunk in zip(self.parts, chunks):
            for (g, n), x in zip(part, chunk):
                pieces[g].append(x.reshape(batch_size, n, *x.shape[1:]))
        return [torch.cat(p, dim=1).flatten(0, 1) for p in pieces]

    def update_layer(
        self,
        block: torch.nn.Module,
        view_chunks: list[list[torch.Tensor]],
        pos_chunks: list[list[torch.Tensor]],
        attn_mask: torch.Tensor | None,
        batch_size: int,
        staging: MemoryAppend,
        index: int,
    ) -> tuple[list[list[torch.Tensor]], torch.Tensor]:
        """attn_mask: bool (Nq, Nm), or float (B, heads, Nq, Nm) with the correspondence bias."""
        """One update layer in streams, on `split` views and positions -> (updated view chunks,
        this layer's input (B, sum N, D))."""
        inputs = [concat_views(chunk, batch_size) for chunk in view_chunks]
        rows = run_streams(block.prepare_memory, inputs)
        stored = staging.keys(index, torch.cat(rows, dim=1))
        jobs = list(zip(view_chunks, pos_chunks, self.rows))

        def update(job):
            chunk, chunk_pos, rows_of_chunk = job
            if attn_mask is None:
                mask = None
            else:
                mask = attn_mask[rows_of_chunk] if attn_mask.dim() == 2 else attn_mask[:, :, rows_of_chunk]
            return block(chunk, chunk_pos, stored, mask, batch_size)

        return run_streams(update, jobs), torch.cat(inputs, dim=1)
