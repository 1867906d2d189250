"""Named presets of a backbone config, with field overrides: one rule for both backbones.

all_to_all_preset("tiny", dec_depth=2)   # same call shape as
online_preset("tiny", dec_depth=3)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

from pano3d.errors import UserError

ConfigT = TypeVar("ConfigT")


def preset_config(kind: str, presets: Mapping[str, ConfigT], name: str, overrides: dict[str, Any]) -> ConfigT:
    """A fresh, validated copy of `presets[name]` (a dataclass config) with `overrides` applied.

    Unknown preset names and unknown override keys are a `UserError` naming the allowed ones."""
    if name not in presets:
        raise UserError(f"unknown {kind} preset {name!r}; allowed presets: {', '.join(presets)}")
    base = presets[name]
    fields = {f.name for f in dataclasses.fields(base)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise UserError(f"unknown {kind} config keys {unknown}; allowed: {', '.join(sorted(fields))}")
    config = dataclasses.replace(base, **overrides)  # type: ignore[type-var]
    config.validate()  # type: ignore[attr-defined]
    return config
