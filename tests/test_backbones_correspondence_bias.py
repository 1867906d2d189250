"""The correspondence bias of the memory cross-attention: beta = 0 is the plain decoder, the
descriptors travel with the memory (update then render equals the same frames in one update pass's
memory), frame streams give the plain result, and the attention follows the descriptors."""

from __future__ import annotations

import pytest
import torch

from pano3d.backbones.online.config import online_preset
from pano3d.backbones.online.model import OnlineBackbone
from pano3d.errors import UserError
from pano3d.runtime.streams import frame_streams


def _images(n: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(1, n, 3, 64, 96, generator=torch.Generator().manual_seed(seed))


def _pair(beta: float) -> tuple[OnlineBackbone, OnlineBackbone]:
    torch.manual_seed(0)
    hybrid = OnlineBackbone(online_preset("tiny", image_tokens="efficientnet_lite0")).eval()
    biased = OnlineBackbone(
        online_preset("tiny", image_tokens="efficientnet_lite0", correspondence_bias=1.0)
    ).eval()
    missing, unexpected = biased.load_state_dict(hybrid.state_dict(), strict=False)
    assert missing == ["decoder.correspondence_bias"] and not unexpected
    with torch.no_grad():
        biased.decoder.correspondence_bias.fill_(beta)
        for m in (hybrid, biased):
            m.image_tokens.project.weight.normal_(0, 0.05)
        biased.image_tokens.project.load_state_dict(hybrid.image_tokens.project.state_dict())
    return hybrid, biased


def _run(model: OnlineBackbone, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Keyframes 0-2 in one update pass, frames 3-4 rendered against that memory."""
    with torch.no_grad():
        memory, first = model.update(model.encode(images[:, :3]))
        second = model.render(model.encode(images[:, 3:]), memory)
    return first.points, second.points


def test_zero_beta_is_the_plain_decoder():
    hybrid, biased = _pair(0.0)
    images = _images(5)
    for a, b in zip(_run(hybrid, images), _run(biased, images)):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)


def test_a_bias_changes_the_geometry_and_streams_give_the_plain_result():
    hybrid, biased = _pair(20.0)
    images = _images(5, seed=1)
    plain, biased_out = _run(hybrid, images), _run(biased, images)
    assert (biased_out[0] - plain[0]).abs().max() > 1e-3 and (biased_out[1] - plain[1]).abs().max() > 1e-3
    with frame_streams(2):
        streamed = _run(biased, images)
    for a, b in zip(biased_out, streamed):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4)


def test_memory_keeps_the_descriptors_of_its_frames():
    _, biased = _pair(20.0)
    images = _images(4, seed=2)
    with torch.no_grad():
        enc = biased.encode(images)
        memory, _ = biased.update(enc)
    depth = biased.decoder.depth
    assert memory.num_layers == depth + 1
    stored = memory.layer(depth)[0]
    torch.testing.assert_close(stored, enc.descriptors[0].flatten(0, 1))
    assert torch.allclose(stored.norm(dim=-1), torch.ones(len(stored)), atol=1e-5)


def test_the_attention_follows_the_descriptors():
    # a frame rendered against a memory holding that same frame: with a large beta every cell's
    # attention peaks on its own cell (its descriptor's cosine with itself is 1)
    _, biased = _pair(200.0)
    images = _images(2, seed=3)
    captured = []

    def hook(module, args):
        captured.append(args[3])  # the float mask: beta * cos, per head

    block = biased.decoder.blocks_dec[0]
    handle = block.cross_attn.register_forward_pre_hook(hook)
    try:
        with torch.no_grad():
            memory, _ = biased.update(biased.encode(images))
            biased.render(biased.encode(images[:, :1]), memory)
    finally:
        handle.remove()
    mask = captured[-1][0, 0]  # render: (Nq, Nm) of head 0, memory = frames 0 and 1
    T = mask.shape[0]
    assert torch.equal(mask[:, :T].argmax(1), torch.arange(T))


def test_bias_needs_the_image_tokens():
    with pytest.raises(UserError, match="correspondence_bias"):
        online_preset("tiny", correspondence_bias=5.0).validate()
