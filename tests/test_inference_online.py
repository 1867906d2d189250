"""The shared online loop: chunked rendering from one keyframe state equals one render of all frames."""

import torch

from pano3d.backbones.online.keyframes import linspace_keyframes
from pano3d.inference.online import render_chunk, update_keyframes
from pano3d.model import Pano3D, pano3d_preset
from pano3d.runtime.precision import resolve_precision


def test_chunks_leave_the_keyframe_state_unchanged_and_match_the_model():
    torch.manual_seed(0)
    model = Pano3D(pano3d_preset("tiny")).eval()
    frames = torch.rand(1, 5, 3, 32, 32)
    autocast = resolve_precision("fp32", torch.device("cpu")).autocast
    with torch.inference_mode():
        state = update_keyframes(model, frames[:, linspace_keyframes(5, 3)], autocast)
        whole = render_chunk(model, frames, state, autocast)
        parts = [render_chunk(model, frames[:, i : i + 2], state, autocast) for i in range(0, 5, 2)]
        again = render_chunk(model, frames, state, autocast)  # the memory is not consumed
        memory, update = model.update(frames[:, [0, 2, 4]])
        direct = model.render(frames, memory, update.segmentation.queries)
    assert state.class_logits.dtype == torch.float32 and state.class_logits.shape[0] == state.queries.shape[1]
    assert whole.points.shape == (5, 32, 32, 3) and whole.mask_logits.shape[1] == 5
    torch.testing.assert_close(again.mask_logits, whole.mask_logits, rtol=0, atol=0)
    torch.testing.assert_close(whole.points, direct.geometry.points[0], rtol=0, atol=0)
    torch.testing.assert_close(whole.mask_logits, direct.segmentation.mask_logits[0], rtol=0, atol=0)
    # geometry is rendered frame by frame against the memory: chunking does not change it (the
    # mask decoder attends over the frames of a chunk together, so masks may differ by chunk)
    torch.testing.assert_close(torch.cat([p.points for p in parts]), whole.points, rtol=1e-4, atol=1e-5)


def test_keyframe_rounding_is_a_parameter():
    assert linspace_keyframes(6, 4) == [0, 2, 3, 5]
    assert linspace_keyframes(6, 4, rounding="floor") == [0, 1, 3, 5]
    assert linspace_keyframes(3, 10) == [0, 1, 2] and linspace_keyframes(4, 0) == [0]
