"""Checking and staging the files a user uploads to `pano3d app`, before any decoding.

`stage_uploads` enforces the limits of `AppConfig` (count, size per file and in all, photo
megapixels read from the file header, accepted suffixes) and copies the files into the session's
inputs/ folder, keeping their names and order. Every refusal is a `UserError` naming the file and
the limit; decoding itself is `pano3d.inference.inputs.collect_inputs`, as for `pano3d predict`.
"""

from __future__ import annotations

import re
import shutil
import warnings
from pathlib import Path

from PIL import Image

from pano3d.app.config import AppConfig, MiB
from pano3d.errors import UserError
from pano3d.inference.inputs import IMAGE_SUFFIXES, VIDEO_SUFFIXES

ACCEPTED_SUFFIXES = tuple(sorted(IMAGE_SUFFIXES | VIDEO_SUFFIXES))


def photo_pixels(path: Path) -> tuple[int, str] | None:
    """(pixel count, 'WxH, ') from the image header without decoding it ('' for the size when PIL
    refuses to open so large a file); None when PIL cannot read the header (the decoder then
    reports the file)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as img:
                return img.width * img.height, f"{img.width}x{img.height}, "
    except Image.DecompressionBombError as exc:  # PIL refuses to open it at all: its message has the count
        found = re.search(r"\((\d+) pixels\)", str(exc))
        return (int(found.group(1)), "") if found else (2**63, "")
    except (OSError, SyntaxError, ValueError):
        return None


def check_uploads(files: list[tuple[Path, str]], config: AppConfig) -> None:
    """files: (path on disk, name the user gave). UserError for the first limit one breaks."""
    if not files:
        raise UserError("no file uploaded: add photos or one video first")
    if len(files) > config.max_files:
        raise UserError(f"{len(files)} files uploaded; the limit is {config.max_files} per run")
    total = 0
    for path, name in files:
        suffix = Path(name).suffix.lower()
        if suffix not in ACCEPTED_SUFFIXES:
            raise UserError(
                f"{name}: not a photo or video this app reads (accepted: {', '.join(ACCEPTED_SUFFIXES)})"
            )
        size = path.stat().st_size
        total += size
        if size == 0:
            raise UserError(f"{name}: the file is empty (0 bytes)")
        if size > config.max_file_mb * MiB:
            raise UserError(f"{name}: {size / MiB:.0f} MB; the limit is {config.max_file_mb} MB per file")
        found = photo_pixels(path) if suffix in IMAGE_SUFFIXES else None
        if found and found[0] > config.max_photo_megapixels * 1e6:
            raise UserError(
                f"{name}: {found[1]}{found[0] / 1e6:.0f} megapixels; the limit is "
                f"{config.max_photo_megapixels:g} megapixels per photo: downscale it first"
            )
    if total > config.max_total_mb * MiB:
        raise UserError(
            f"{total / MiB:.0f} MB uploaded in all; the limit is {config.max_total_mb} MB per run"
        )


def stage_uploads(files: list[tuple[Path, str]], inputs_dir: Path, config: AppConfig) -> list[Path]:
    """Check `files`, then copy them to inputs_dir/<index>/<name> (replacing earlier inputs);
    returns the copies in upload order. Messages about a copy name the file as the user did
    (`user_message`)."""
    check_uploads(files, config)
    shutil.rmtree(inputs_dir, ignore_errors=True)
    staged = []
    for index, (path, name) in enumerate(files):
        target = inputs_dir / f"{index:04d}" / Path(name).name
        target.parent.mkdir(parents=True)
        shutil.copyfile(path, target)
        staged.append(target)
    return staged


def user_message(exc: UserError, staged: list[Path]) -> str:
    """The message of `exc` with each staged copy's path replaced by the name the user gave."""
    text = str(exc)
    for path in sorted(staged, key=lambda p: -len(str(p))):
        text = text.replace(str(path), path.name)
    return text
