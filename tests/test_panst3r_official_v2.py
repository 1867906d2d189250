"""v2 modules (input mixer, LoftUp) against the official naver/panst3r modules, run side by side.

There is no v2 fixture; when the official sources are available locally this test imports the
official `LoftUpUpscaler` / `InputMixer` module files (with their croco dependency) and compares
them with ours on random weights. Set PANO3D_OFFICIAL_SRC to a folder holding `panst3r/` (naver/panst3r
tree) and `croco/` (naver/croco tree); skipped otherwise.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import types
from pathlib import Path

import pytest
import torch

from pano3d.panst3r.config import InputMixerConfig
from pano3d.panst3r.decoder import InputMixer
from pano3d.panst3r.loftup import LoftUpUpscaler

SRC = Path(os.environ.get("PANO3D_OFFICIAL_SRC", "/nonexistent"))
pytestmark = pytest.mark.skipif(
    not (SRC / "panst3r" / "src" / "panst3r").is_dir() or not (SRC / "croco" / "models").is_dir(),
    reason="official sources not available (set PANO3D_OFFICIAL_SRC)",
)


@pytest.fixture(scope="module")
def official():
    saved = dict(sys.modules)
    sys.path.insert(0, str(SRC))
    root = SRC / "panst3r" / "src" / "panst3r"

    def package(name, path=None):
        module = types.ModuleType(name)
        module.__path__ = [str(path)] if path else []
        sys.modules[name] = module
        return module

    def load(name, path):
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module

    try:
        from croco.models.pos_embed import RoPE2D

        packages = [("panst3r", root), ("panst3r.model", root / "model"),
                    ("panst3r.model.upscalers", root / "model" / "upscalers")]  # fmt: skip
        packages += [(name, None) for name in ("must3r", "must3r.model", "must3r.model.blocks")]
        for name, path in packages:
            package(name, path)
        pos_embed = types.ModuleType("must3r.model.blocks.pos_embed")
        pos_embed.get_pos_embed = lambda name: RoPE2D(float(name[len("RoPE") :]))
        sys.modules["must3r.model.blocks.pos_embed"] = pos_embed
        load("panst3r.model.blocks", root / "model" / "blocks.py")
        loftup = load("panst3r.model.upscalers.loftup", root / "model" / "upscalers" / "loftup.py")
        mixer = load("panst3r.model.input_mixer", root / "model" / "input_mixer.py")
        yield loftup, mixer
    finally:
        sys.path.remove(str(SRC))
        for name in set(sys.modules) - set(saved):
            del sys.modules[name]


def _randomise(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn_like(p) * (0.5 if p.dim() < 2 else p.shape[-1] ** -0.5))


@pytest.mark.parametrize("H, W", [(64, 96), (96, 64)])
def test_loftup_matches_official(official, H, W):
    torch.manual_seed(0)
    theirs = official[0].LoftUpUpscaler(input_dim=48, dim=32, n_freqs=6, num_heads=4, num_layers=2).eval()
    _randomise(theirs)
    ours = LoftUpUpscaler(48, 32, 2, 6, 4, 2).eval()
    ours.load_state_dict(theirs.state_dict(), strict=True)
    tokens, image = torch.randn(1, (H // 16) * (W // 16), 48), torch.rand(1, 3, H, W) * 2 - 1
    with torch.no_grad():
        fpn, masks = theirs((tokens, image), (H, W))  # what the official landscape wrapper calls
        memory, our_masks = ours(tokens, image, (H // 16, W // 16))
    if H > W:  # the official wrapper transposes both outputs of a portrait view
        fpn, masks = [f.swapaxes(2, 3) for f in fpn], masks.swapaxes(2, 3)
        memory = memory.swapaxes(2, 3)  # done by PanSt3R.view_features in "official" mode
    assert torch.allclose(memory, fpn[0], rtol=1e-5, atol=1e-6)
    assert our_masks.shape == masks.shape
    assert ((our_masks - masks).abs().max() / masks.abs().max()) < 1e-5


def test_input_mixer_matches_official(official):
    torch.manual_seed(0)
    theirs = official[1].InputMixer([512, 512], 16, 40, 32, num_heads=4, num_layers=2, ff_dim_mult=4).eval()
    _randomise(theirs)
    ours = InputMixer(40, InputMixerConfig(32, 4, 2, 4)).eval()
    ours.load_state_dict(theirs.state_dict(), strict=True)
    x = torch.randn(1, 24, 40)
    pos = torch.cartesian_prod(torch.arange(4), torch.arange(6))[None]
    with torch.no_grad():
        want, got = theirs(x, pos), ours(x, pos)
    assert ((got - want).abs().max() / want.abs().max()) < 1e-5
