"""What the page shows of a session's result/ folder: the segments table, the per-frame images,
and the whole folder as one zip."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

from pano3d.app.sessions import Session
from pano3d.utils.atomic import atomic_path

SEGMENT_COLUMNS = ["id", "class", "kind", "score", "points", "pixels"]
ZIP_ROOT = "pano3d_result"


def segment_rows(result_dir: Path) -> list[list]:
    """One row per segment of result/segments.json, in its order (decreasing score)."""
    document = json.loads((result_dir / "segments.json").read_text(encoding="utf-8"))
    return [
        [
            s["id"],
            s["class_name"],
            "thing" if s["is_thing"] else "stuff",
            round(float(s["score"]), 3),
            int(s["point_count"]),
            int(s["pixel_count"]),
        ]
        for s in document["segments"]
    ]


def frame_images(folder: Path) -> list[tuple[str, str]]:
    """(path, caption) of every .jpg in `folder` in name order (overlay/ or query/<text>/)."""
    if not folder.is_dir():
        return []
    return [(str(p), p.stem) for p in sorted(folder.glob("*.jpg"))]


def result_zip(session: Session) -> Path:
    """session.zip_path holding result/ under pano3d_result/, (re)built when missing (a run or a
    query removes it), atomically."""
    if session.zip_path.is_file():
        return session.zip_path
    with atomic_path(session.zip_path, suffix=".zip") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            for path in sorted(session.result_dir.rglob("*")):
                if path.is_file():
                    archive.write(path, f"{ZIP_ROOT}/{path.relative_to(session.result_dir).as_posix()}")
    return session.zip_path
