"""Helpers shared by the reliability tests: run the CLI in-process, snapshot folders, bad files."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.cli.main import main


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """Run `pano3d ARGV` in-process; returns (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def snapshot(path: Path) -> dict[str, bytes] | None:
    """Every file under `path` (relative name -> bytes, hidden temp files included); None if absent."""
    path = Path(path)
    if not path.exists():
        return None
    if path.is_file():
        return {".": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def folder_entries(folder: Path) -> list[str]:
    """Names directly in `folder` (to spot leftover temp folders next to an output)."""
    return sorted(p.name for p in Path(folder).iterdir())


def assert_user_error(code: int, err: str, *fragments: str) -> None:
    """Exit code 2, exactly one line on stderr, no traceback, the expected words in the message."""
    assert code == 2, f"exit code {code}, stderr: {err!r}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one stderr line, got {lines!r}"
    assert "Traceback" not in err and "internal error" not in err, err
    for fragment in fragments:
        assert fragment.lower() in err.lower(), f"{fragment!r} not in {err!r}"


def write_image(path: Path, image: np.ndarray | Image.Image, **save_kwargs) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = image if isinstance(image, Image.Image) else Image.fromarray(image)
    img.save(path, **save_kwargs)
    return path


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height (8-bit RGB) with a tiny, wrong IDAT: nothing is allocated
    unless a decoder believes the header."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", zlib.compress(b"\x00" * 16))
        + png_chunk(b"IEND", b"")
    )
