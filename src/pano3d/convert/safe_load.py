"""Loading untrusted official checkpoints without executing them.

* `load_checkpoint`: `torch.load(weights_only=True)` with only `argparse.Namespace` allowed in
  addition to tensors and plain containers (scoped with `torch.serialization.safe_globals`, no
  global state change). Any other object in the pickle (e.g. a `__reduce__` payload) is refused
  with a one-line `UserError` before it can run.
* `parse_constructor`: reads a constructor string such as
  `Dust3rEncoder(img_size=(224, 224), patch_size=16)` with `ast`: the class must be one of the
  allowed names, arguments must be keywords with literal values (or a few named constants), and
  nothing is ever evaluated.
"""

from __future__ import annotations

import argparse
import ast
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from pano3d.errors import UserError


def _first_line_of_refusal(exc: Exception) -> str:
    text = str(exc)
    match = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if match:
        return f"it references {match.group(1)!r}"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[0][:300] if lines else type(exc).__name__


def load_checkpoint(path: str | Path) -> Any:
    """Unpickle `path` (a `torch.save` file) allowing only tensors, plain data and argparse.Namespace."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    try:
        # a damaged file can look like a pickle of an unknown protocol: torch warns, then fails
        with torch.serialization.safe_globals([argparse.Namespace]), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise UserError(
            f"refusing to load {path}: the pickle contains objects other than tensors and plain data "
            f"({_first_line_of_refusal(exc)}); only unmodified official checkpoints can be converted"
        ) from None
    except Exception as exc:  # damaged bytes fail in arbitrary ways (IndexError, KeyError, ...)
        raise UserError(f"cannot read checkpoint {path}: {_first_line_of_refusal(exc)}") from None


def parse_constructor(
    text: str,
    allowed_classes: set[str] | frozenset[str],
    where: str,
    named_constants: dict[str, Any] | None = None,
) -> tuple[str, dict[str, Any]]:
    """`"Name(a=1, b='x', c=(2, 3))"` -> ("Name", {"a": 1, "b": "x", "c": (2, 3)}).

    where: what the string is, for error messages (e.g. "checkpoint args.encoder").
    named_constants: dotted names accepted as values, mapped to Python values (e.g.
    {"ActivationType.NORM_EXP": "norm_exp"}).
    """
    if not isinstance(text, str):
        raise UserError(f"{where}: expected a constructor string, got {type(text).__name__}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise UserError(f"{where}: cannot parse constructor string {text!r}: {exc.msg}") from None
    call = tree.body
    if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name):
        raise UserError(f"{where}: expected 'ClassName(key=value, ...)', got {text!r}")
    name = call.func.id
    if name not in allowed_classes:
        raise UserError(
            f"{where}: class {name!r} is not supported; expected one of {', '.join(sorted(allowed_classes))}"
        )
    if call.args:
        raise UserError(f"{where}: positional arguments are not supported in {text!r}; use key=value")
    constants = named_constants or {}
    kwargs: dict[str, Any] = {}
    for keyword in call.keywords:
        if keyword.arg is None:
            raise UserError(f"{where}: '**' arguments are not supported in {text!r}")
        node = keyword.value
        dotted = ast.unparse(node) if isinstance(node, (ast.Name, ast.Attribute)) else None
        if dotted is not None and dotted in constants:
            kwargs[keyword.arg] = constants[dotted]
            continue
        try:
            kwargs[keyword.arg] = ast.literal_eval(node)
        except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
            raise UserError(
                f"{where}: argument {keyword.arg}={ast.unparse(node)} is not a literal value; "
                "only numbers, strings, booleans, None and tuples / lists of them are accepted"
            ) from None
    return name, kwargs
