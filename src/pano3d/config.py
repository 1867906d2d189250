"""Typed dataclass configs, serialisable to JSON / YAML.

Every config in pano3d is a plain `@dataclass`. This module turns them into dicts and back with
validation: an unknown key or a value of the wrong type raises `UserError` naming the key and the
allowed keys / values. `Literal[...]` fields are checked against their choices.

    cfg = from_dict(TrainConfig, yaml.safe_load(text))
    cfg = apply_overrides(cfg, ["optim.lr=3e-4", "model.preset=small"])
    save_config(cfg, "run/config.json")
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from pano3d.errors import UserError
from pano3d.utils.atomic import atomic_write_text

T = TypeVar("T")
_YAML11_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def to_dict(cfg: Any) -> Any:
    """Recursively convert a dataclass (or containers of them) into JSON-compatible values."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {str(k): to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, Path):
        return str(cfg)
    return cfg


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, key: str) -> Any:
    """Check / convert `value` to type `tp`; `key` is the dotted path used in error messages."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin is Union or (hasattr(types, "UnionType") and isinstance(tp, types.UnionType)):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, key)
            except UserError as exc:
                errors.append(str(exc))
        raise UserError(f"config key '{key}': {value!r} is not a valid {_type_name(tp)}")
    if origin is typing.Literal:
        choices = get_args(tp)
        if value not in choices:
            allowed = ", ".join(repr(c) for c in choices)
            raise UserError(f"config key '{key}': {value!r} is not allowed; allowed values: {allowed}")
        return value
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise UserError(f"config key '{key}': expected a mapping for {tp.__name__}, got {value!r}")
        return from_dict(tp, value, prefix=key)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise UserError(f"config key '{key}': expected a list, got {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise UserError(f"config key '{key}': expected {len(args)} values, got {len(value)}")
            return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        items = [_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise UserError(f"config key '{key}': expected a mapping, got {value!r}")
        _, vt = get_args(tp) or (Any, Any)
        return {k: _convert(vt, v, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise UserError(f"config key '{key}': expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise UserError(f"config key '{key}': expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and _YAML11_FLOAT.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 reads `3e-4` (no dot) as a string
        raise UserError(f"config key '{key}': expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise UserError(f"config key '{key}': expected a string, got {value!r}")
    if tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
        raise UserError(f"config key '{key}': expected a path, got {value!r}")
    return value


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping, validating keys and value types.

    Missing keys take the dataclass defaults; unknown keys raise `UserError` listing the allowed
    keys. After construction, the dataclass's own `validate()` (if any) is called.
    """
    if not isinstance(data, dict):
        raise UserError(f"config {prefix or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in '{prefix}'" if prefix else ""
        raise UserError(
            f"unknown config key{'s' if len(unknown) > 1 else ''} {', '.join(repr(u) for u in unknown)}"
            f"{where}; allowed keys: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(hints[name], value, key)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def _parse_scalar(text: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _unwrap_optional(tp: Any) -> Any:
    """`X | None` -> X (when X is the only other member); anything else unchanged."""
    origin = get_origin(tp)
    if origin is Union or (hasattr(types, "UnionType") and isinstance(tp, types.UnionType)):
        members = [a for a in get_args(tp) if a is not type(None)]
        if len(members) == 1:
            return members[0]
    return tp


def _child_type(tp: Any, node: dict, part: str, shown: str, item: str) -> Any:
    """The type of key `part` inside a mapping of type `tp` (None = free-form, anything goes).

    A dataclass may name the dataclass behind one of its free-form mapping fields with a class
    attribute `OVERRIDE_TYPES = {field: callable(that dataclass's own data) -> type}` (e.g. the
    task's options, whose class depends on `task.name`), so overrides reach keys that are not in
    the file yet and a wrong key lists every valid one.
    """
    if dataclasses.is_dataclass(tp):
        fields = {f.name for f in dataclasses.fields(tp) if f.init}
        if part not in fields:
            raise UserError(
                f"override {item!r}: unknown config key '{shown}'; allowed keys: {', '.join(sorted(fields))}"
            )
        resolver = getattr(tp, "OVERRIDE_TYPES", {}).get(part)
        return resolver(node) if resolver is not None else _unwrap_optional(get_type_hints(tp)[part])
    if get_origin(tp) is dict:
        args = get_args(tp)
        return _unwrap_optional(args[1]) if args and args[1] is not Any else None
    return None


def apply_overrides(cfg: T, overrides: list[str]) -> T:
    """Return a copy of `cfg` with `key.sub=value` overrides applied (values parsed as YAML).

    Any key the config's dataclasses define can be set, also one that the file left out (a missing
    or null section is created, e.g. `task.options.real_val_data.root=D`); an unknown key stops
    with the full list of keys valid at that level.
    """
    data = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise UserError(f"override {item!r} must look like key=value (e.g. optim.lr=1e-4)")
        key, text = item.split("=", 1)
        node, tp = data, type(cfg)
        parts = key.strip().split(".")
        for i, part in enumerate(parts):
            shown = ".".join(parts[: i + 1])
            child = _child_type(tp, node, part, shown, item)
            if i == len(parts) - 1:
                break
            if node.get(part) is None:
                node[part] = {}  # a section left out of the file: from_dict fills its defaults
            if not isinstance(node[part], dict):
                raise UserError(f"override {item!r}: config key '{shown}' holds a value, not a section")
            node, tp = node[part], child
        if tp is None and not isinstance(node, dict):
            raise UserError(f"override {item!r}: unknown config key '{key}'")
        node[parts[-1]] = _parse_scalar(text)
    return from_dict(type(cfg), data)


def _one_line_parse_error(exc: Exception) -> str:
    """YAML errors span several lines (with a source excerpt): keep the problem and its location."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if mark is not None and problem:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())


def load_config(cls: type[T], path: str | Path) -> T:
    """Load a JSON or YAML file into dataclass `cls` (format chosen by extension)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"config file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read config file {path}: {exc}") from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
    except Exception as exc:  # yaml / json errors carry a location
        raise UserError(
            f"config file {path} is not valid {path.suffix[1:] or 'json'}: {_one_line_parse_error(exc)}"
        ) from None
    return from_dict(cls, data)


def save_config(cfg: Any, path: str | Path) -> None:
    """Write `cfg` as indented JSON (or YAML for .yaml/.yml), atomically."""
    path = Path(path)
    data = to_dict(cfg)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        text = yaml.safe_dump(data, sort_keys=False)
    else:
        text = json.dumps(data, indent=2) + "\n"
    atomic_write_text(path, text)
