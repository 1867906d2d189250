from dataclasses import dataclass, field
from typing import Literal

import pytest

from pano3d.config import apply_overrides, from_dict, load_config, save_config, to_dict
from pano3d.errors import UserError


@dataclass
class Inner:
    lr: float = 1e-4
    mode: Literal["kv", "norm_y"] = "kv"


@dataclass
class Outer:
    name: str = "x"
    steps: int = 10
    sizes: tuple[int, int] = (224, 224)
    inner: Inner = field(default_factory=Inner)


def test_round_trip_json_yaml(tmp_path):
    cfg = Outer(name="y", inner=Inner(lr=3e-4, mode="norm_y"))
    for name in ("c.json", "c.yaml"):
        save_config(cfg, tmp_path / name)
        assert load_config(Outer, tmp_path / name) == cfg
    assert to_dict(cfg)["inner"]["mode"] == "norm_y"


def test_unknown_key_names_key_and_allowed():
    with pytest.raises(UserError, match=r"unknown config key 'lrr' in 'inner'; allowed keys: lr, mode"):
        from_dict(Outer, {"inner": {"lrr": 1}})


def test_literal_lists_allowed_values():
    with pytest.raises(UserError, match=r"inner.mode.*allowed values: 'kv', 'norm_y'"):
        from_dict(Outer, {"inner": {"mode": "raw"}})


def test_type_errors_name_key():
    with pytest.raises(UserError, match="'steps': expected an integer"):
        from_dict(Outer, {"steps": "ten"})
    with pytest.raises(UserError, match=r"'sizes': expected 2 values"):
        from_dict(Outer, {"sizes": [1, 2, 3]})


def test_overrides():
    cfg = apply_overrides(Outer(), ["inner.lr=0.5", "sizes=[64, 32]"])
    assert cfg.inner.lr == 0.5 and cfg.sizes == (64, 32)
    with pytest.raises(UserError, match="unknown config key 'inner.nope'"):
        apply_overrides(Outer(), ["inner.nope=1"])
    with pytest.raises(UserError, match="key=value"):
        apply_overrides(Outer(), ["inner.lr"])
