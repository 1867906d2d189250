"""Both backbones' presets: one call shape `<kind>_preset(name, **overrides)` (backbones/presets.py)."""

from __future__ import annotations

import inspect

import pytest

from pano3d.backbones.all_to_all.config import PRESETS, all_to_all_preset
from pano3d.backbones.online.config import online_preset
from pano3d.errors import UserError


def test_both_preset_functions_have_the_same_signature():
    assert str(inspect.signature(all_to_all_preset)).split(" ->")[0] == "(name: 'str', **overrides)"
    assert str(inspect.signature(online_preset)).split(" ->")[0] == "(name: 'str', **overrides)"


@pytest.mark.parametrize("make, name", [(all_to_all_preset, "tiny"), (online_preset, "tiny")])
def test_overrides_apply_and_the_preset_table_is_not_changed(make, name):
    plain = make(name)
    changed = make(name, dec_depth=3)
    assert changed.dec_depth == 3 and plain.dec_depth != 3
    assert make(name) == plain  # a fresh copy each time
    assert changed is not make(name, dec_depth=3)


def test_all_to_all_preset_is_a_copy_of_the_table():
    config = all_to_all_preset("small")
    config.dec_depth = 99
    assert PRESETS["small"].dec_depth == 24 and all_to_all_preset("small").dec_depth == 24


KINDS = [(all_to_all_preset, "all-to-all"), (online_preset, "online backbone")]


@pytest.mark.parametrize("make, kind", KINDS)
def test_unknown_names_and_keys_are_user_errors(make, kind):
    with pytest.raises(UserError, match=f"unknown {kind} preset 'huge'; allowed presets: tiny, small, base"):
        make("huge")
    with pytest.raises(UserError, match=rf"unknown {kind} config keys \['depthh'\]; allowed: .*dec_depth"):
        make("tiny", depthh=1)


def test_overrides_are_validated():
    with pytest.raises(UserError, match="dec_depth must be >= 2"):
        all_to_all_preset("tiny", dec_depth=1)
