import threading

import pytest
import torch

from pano3d.backbones.online import OnlineBackbone, online_preset
from pano3d.backbones.online.decoder import DecoderGroup
from pano3d.runtime.streams import frame_streams, run_streams, split_evenly, stream_count


def test_split_evenly_covers_every_item_once():
    assert split_evenly(5, 2) == [slice(0, 2), slice(2, 5)]
    assert split_evenly(2, 4) == [slice(0, 1), slice(1, 2)]
    for items in range(1, 12):
        for parts in range(1, 5):
            covered = [i for s in split_evenly(items, parts) for i in range(items)[s]]
            assert covered == list(range(items))


def test_streams_only_for_cpu_inference_inside_the_context():
    with torch.no_grad():
        assert stream_count(8, "cpu") == 1  # off outside frame_streams
        with frame_streams(3):
            assert stream_count(8, "cpu") == 3
            assert stream_count(2, "cpu") == 2
            assert stream_count(1, "cpu") == 1
            assert stream_count(8, "meta") == 1
    with frame_streams(3):
        assert stream_count(8, "cpu") == 1  # autograd records: never split
    with pytest.raises(ValueError, match=">= 1"):
        with frame_streams(0):
            pass


def test_run_streams_keeps_order_modes_and_threads_and_never_nests():
    threads = torch.get_num_threads()
    seen = []

    def work(x):
        seen.append(
            (
                threading.current_thread().name,
                torch.is_inference_mode_enabled(),
                torch.get_num_threads(),
                stream_count(4, "cpu"),
            )
        )
        return x * 2

    with frame_streams(2), torch.inference_mode():
        out = run_streams(work, [torch.ones(2), torch.full((3,), 3.0)])
    assert [o.tolist() for o in out] == [[2.0, 2.0], [6.0, 6.0, 6.0]]
    assert len({name for name, *_ in seen}) == 2  # really two threads
    assert all(inference and n == 1 and nested == 1 for _, inference, n, nested in seen)
    assert torch.get_num_threads() == threads


def test_a_failing_stream_raises_after_every_stream_ended():
    finished = []

    def work(i):
        if i == 0:
            raise RuntimeError("first failed")
        finished.append(i)
        return i

    with frame_streams(2), torch.no_grad():
        with pytest.raises(RuntimeError, match="first failed"):
            run_streams(work, [0, 1])
    assert finished == [1]


@pytest.fixture(scope="module")
def tiny_backbone():
    torch.manual_seed(0)
    return OnlineBackbone(online_preset("tiny")).eval()


@pytest.mark.parametrize("batch", [1, 2])
def test_online_backbone_in_streams_equals_the_plain_run(tiny_backbone, batch):
    """Encoder frames and rendered views split over streams: same tokens, memory and pointmaps."""
    model = tiny_backbone
    images = torch.rand(batch, 5, 3, 64, 64, generator=torch.Generator().manual_seed(1))

    def run():
        enc = model.encode(images)
        memory, _ = model.update(enc)
        return enc.tokens, memory.layer(0), model.render(enc, memory).points

    with torch.inference_mode():
        plain = run()
        with frame_streams(2):
            split = run()
    for a, b in zip(plain, split):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)


def test_render_streams_keep_group_order_and_features(tiny_backbone):
    """Two aspect-ratio groups, split across streams mid-group: outputs per group in view order."""
    model = tiny_backbone
    gen = torch.Generator().manual_seed(2)
    wide = model.encode(torch.rand(1, 3, 3, 48, 64, generator=gen))
    tall = model.encode(torch.rand(1, 2, 3, 64, 48, generator=gen))
    groups = [DecoderGroup(e.tokens, e.pos, e.image_size) for e in (wide, tall)]
    with torch.inference_mode():
        memory = model.decode_groups(groups).memory
        plain = model.decoder(groups, memory, render=True, return_all_features=True)
        with frame_streams(3):
            split = model.decoder(groups, memory, render=True, return_all_features=True)
    assert split.memory is memory
    for a, b in zip(plain.raw, split.raw):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    for fa, fb in zip(plain.features, split.features):
        assert len(fa) == len(fb)
        for a, b in zip(fa, fb):
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)


def test_all_to_all_backbone_in_streams_equals_the_plain_run():
    """Encoder, frame-attention blocks and heads split over frames: the same outputs."""
    from pano3d.backbones.all_to_all import AllToAllBackbone, all_to_all_preset

    torch.manual_seed(0)
    model = AllToAllBackbone(all_to_all_preset("tiny")).eval()
    images = torch.rand(1, 3, 3, 56, 70, generator=torch.Generator().manual_seed(3))
    with torch.inference_mode():
        plain = model(images)
        with frame_streams(2):
            split = model(images)
    for name in ("points", "local_points", "conf", "camera_poses", "dec_features", "enc_features"):
        torch.testing.assert_close(getattr(split, name), getattr(plain, name), rtol=1e-5, atol=1e-6)


def test_update_streams_split_groups_mid_group_and_keep_the_memory(tiny_backbone):
    """An update of two aspect-ratio groups onto a memory, in 3 streams: same memory, tokens, raw."""
    model = tiny_backbone
    gen = torch.Generator().manual_seed(4)
    first = model.encode(torch.rand(1, 2, 3, 64, 64, generator=gen))
    wide = model.encode(torch.rand(1, 3, 3, 48, 64, generator=gen))
    tall = model.encode(torch.rand(1, 2, 3, 64, 48, generator=gen))
    groups = [DecoderGroup(e.tokens, e.pos, e.image_size) for e in (wide, tall)]
    with torch.inference_mode():
        memory = model.update(first)[0]
        plain = model.decode_groups(groups, memory.clone())
        with frame_streams(3):
            split = model.decode_groups(groups, memory.clone())
    assert split.memory.num_tokens == plain.memory.num_tokens == memory.num_tokens + 5 * 12
    for layer in range(plain.memory.num_layers):
        torch.testing.assert_close(split.memory.layer(layer), plain.memory.layer(layer), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(split.memory.labels, plain.memory.labels)
    for a, b in zip(plain.raw, split.raw):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
