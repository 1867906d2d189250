"""The decoder memory of the online backbone, kept in pre-allocated growing buffers.

The official MUSt3R code re-concatenates every layer's memory on each update, which copies the
whole memory every time (quadratic in the number of keyframes). Here each layer owns a buffer
`(B, capacity, D_mem)` of which the first `num_tokens` rows are valid; an update writes the new
rows in place and doubles the capacity when full. Values are identical to concatenation.

Several `Memory` objects may share buffers (an update returns a new `Memory`; the old one stays
valid because rows below its `num_tokens` are never rewritten by an append). A shared cell records
how many rows are in use; appending from a `Memory` that is not the newest one, or while autograd
records (training through the memory), falls back to building fresh tensors, so no earlier
`Memory` or autograd graph is ever modified.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

_MIN_CAPACITY = 64


@dataclass
class Memory:
    """Per-layer memory tokens, their image labels and the official counters.

    buffers:          L tensors (B, capacity, D_mem); rows [:num_tokens] are valid. D_mem is 2*D in
                      `kv` mode (keys | values), D otherwise.
    label_buffer:     (B, capacity) int64: image id of each memory token.
    num_images:       images added so far (official `mem_nimgs`).
    protected_images / protected_tokens: official counters (equal to num_images / num_tokens at
                      inference; kept for parity).
    """

    buffers: list[torch.Tensor]
    label_buffer: torch.Tensor
    num_tokens: int = 0
    num_images: int = 0
    protected_images: int = 0
    protected_tokens: int = 0
    _rows_in_use: list[int] = field(default_factory=lambda: [0], repr=False, compare=False)

    @classmethod
    def empty(
        cls,
        num_layers: int,
        batch_size: int,
        token_dim: int,
        device=None,
        dtype: torch.dtype = torch.float32,
        layer_dims: list[int] | None = None,
    ) -> Memory:
        """layer_dims: per-layer widths where they differ from `token_dim` (an extra stored layer)."""
        dims = layer_dims or [token_dim] * num_layers
        buffers = [torch.zeros(batch_size, 0, d, device=device, dtype=dtype) for d in dims]
        labels = torch.zeros(batch_size, 0, dtype=torch.int64, device=device)
        return cls(buffers, labels)

    @property
    def num_layers(self) -> int:
        return len(self.buffers)

    @property
    def batch_size(self) -> int:
        return self.label_buffer.shape[0]

    @property
    def capacity(self) -> int:
        return self.label_buffer.shape[1]

    @property
    def token_dim(self) -> int:
        return self.buffers[0].shape[-1]

    def layer(self, index: int) -> torch.Tensor:
        """(B, num_tokens, D_mem) valid tokens of layer `index` (a view, do not modify)."""
        return self.buffers[index][:, : self.num_tokens]

    @property
    def labels(self) -> torch.Tensor:
        """(B, num_tokens) int64 image id of each token (a view)."""
        return self.label_buffer[:, : self.num_tokens]

    @property
    def counters(self) -> tuple[int, int, int]:
        """(num_images, protected_images, protected_tokens) as in the official memory tuple."""
        return self.num_images, self.protected_images, self.protected_tokens

    def clone(self) -> Memory:
        """Independent compact copy (capacity = num_tokens)."""
        return Memory(
            [self.layer(i).clone() for i in range(self.num_layers)],
            self.labels.clone(),
            self.num_tokens,
            self.num_images,
            self.protected_images,
            self.protected_tokens,
            [self.num_tokens],
        )

    def to(self, device=None, dtype: torch.dtype | None = None) -> Memory:
        """Compact copy on another device / dtype (labels stay int64)."""
        out = self.clone()
        out.buffers = [b.to(device=device, dtype=dtype) for b in out.buffers]
        out.label_buffer = out.label_buffer.to(device)
        return out

    def image_ids(self) -> list[int]:
        """Sorted image ids present in the memory."""
        return [int(v) for v in torch.unique(self.labels[0])] if self.num_tokens else []

    def remove_images(self, image_ids: list[int]) -> Memory:
        """Compact copy without the tokens of `image_ids` (official `_remove_from_mem`); counters kept."""
        keep = ~torch.isin(self.labels[0], torch.as_tensor(image_ids, device=self.label_buffer.device))
        kept = int(keep.sum())
        return Memory(
            [self.layer(i)[:, keep].clone() for i in range(self.num_layers)],
            self.labels[:, keep].clone(),
            kept,
            self.num_images,
            self.protected_images,
            self.protected_tokens,
            [kept],
        )

    def overwrite_image_tokens(self, image_id: int, tokens: list[torch.Tensor]) -> None:
        """In place: replace the tokens of image `image_id` in every layer by `tokens[l]` (B, n, D_mem).

        Used by the offline refinement passes; the token count of the image must not change.
        Every `Memory` sharing these buffers sees the change (as in the official in-place write).
        """
        rows = (self.labels[0] == image_id).nonzero().squeeze(1)
        if rows.numel() != tokens[0].shape[1]:
            raise ValueError(f"image {image_id} has {rows.numel()} memory tokens, got {tokens[0].shape[1]}")
        for layer, new in zip(self.buffers, tokens):
            layer[:, rows] = new.to(layer.dtype)


class MemoryAppend:
    """Append `num_new` tokens per layer to `memory` in two steps, as the official update pass does.

    During the pass each layer attends to `memory + its pre-feedback new tokens` (`keys`); after the
    pass the feedback-corrected tokens are stored (`commit`). `keys` can also be used alone (the
    offline refinement replays images without appending them).

    in_place: write into the shared growing buffers (no copies). False when autograd is recording
    or when `memory` is not the newest user of its buffers; then fresh tensors are built.
    """

    def __init__(self, memory: Memory, num_new: int, in_place: bool) -> None:
        self.base = memory
        self.num_new = num_new
        self.start = memory.num_tokens
        self.in_place = (
            in_place
            and memory._rows_in_use[0] == memory.num_tokens
            and not any(b.requires_grad for b in memory.buffers)
            # tensors made under torch.inference_mode() cannot be written outside of it
            and (torch.is_inference_mode_enabled() or not memory.label_buffer.is_inference())
        )
        self._buffers = list(memory.buffers)
        self._labels = memory.label_buffer
        self._rows_in_use = memory._rows_in_use
        self._grown = [False] * memory.num_layers

    def _ensure_capacity(self, index: int, like: torch.Tensor) -> torch.Tensor:
        buffer = self._buffers[index]
        needed = self.start + self.num_new
        if buffer.shape[1] < needed:
            capacity = max(needed, 2 * buffer.shape[1], _MIN_CAPACITY)
            dtype = self._dtype(index, like)
            grown = torch.empty(buffer.shape[0], capacity, like.shape[-1], dtype=dtype, device=like.device)
            grown[:, : self.start] = buffer[:, : self.start]
            self._buffers[index] = buffer = grown
            self._grown[index] = True
        return buffer

    def _dtype(self, index: int, like: torch.Tensor) -> torch.dtype:
        """Memory dtype: the first tokens' dtype (e.g. bf16 under autocast), then kept."""
        return like.dtype if self.start == 0 else self._buffers[index].dtype

    def keys(self, index: int, new_tokens: torch.Tensor) -> torch.Tensor:
        """new_tokens (B, num_new, D_mem) -> (B, num_tokens + num_new, D_mem) memory for this pass."""
        if not self.in_place:
            dtype = self._dtype(index, new_tokens)
            return torch.cat((self.base.layer(index).to(dtype), new_tokens.to(dtype)), dim=1)
        buffer = self._ensure_capacity(index, new_tokens)
        buffer[:, self.start : self.start + self.num_new] = new_tokens.to(buffer.dtype)
        return buffer[:, : self.start + self.num_new]

    def commit(
        self, final_tokens: list[torch.Tensor], new_labels: torch.Tensor, num_new_images: int
    ) -> Memory:
        """Store the final tokens (B, num_new, D_mem) per layer and labels (B, num_new) -> new Memory."""
        end = self.start + self.num_new
        if self.in_place:
            buffers = [self._ensure_capacity(i, t) for i, t in enumerate(final_tokens)]
            for buffer, tokens in zip(buffers, final_tokens):
                buffer[:, self.start : end] = tokens.to(buffer.dtype)
            labels = self._labels
            if any(self._grown) or labels.shape[1] < end:
                # labels keep the capacity of the layer buffers; fresh buffers get a fresh in-use cell,
                # the old buffers keep theirs for the Memory objects that still use them
                grown = torch.empty(
                    labels.shape[0], buffers[0].shape[1], dtype=labels.dtype, device=labels.device
                )
                grown[:, : self.start] = labels[:, : self.start]
                labels = grown
                rows = [end]
            else:
                rows = self._rows_in_use
                rows[0] = end
            labels[:, self.start : end] = new_labels
        else:
            buffers = [
                torch.cat((self.base.layer(i).to(self._dtype(i, t)), t.to(self._dtype(i, t))), dim=1)
                for i, t in enumerate(final_tokens)
            ]
            labels = torch.cat((self.base.labels, new_labels), dim=1)
            rows = [end]
        images = self.base.num_images + num_new_images
        return Memory(buffers, labels, end, images, images, end, rows)
