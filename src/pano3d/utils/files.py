"""Small readers shared by the loaders: a JSON file as one `UserError` line when it is unreadable."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pano3d.errors import UserError


def read_json(path: str | Path) -> Any:
    """The parsed contents of a UTF-8 JSON file; `UserError("cannot read PATH: why")` otherwise."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"cannot read {path}: {exc}") from None
