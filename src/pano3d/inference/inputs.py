"""Reading user inputs: image files, folders and videos, converted to RGB uint8 frames.

Every failure is a `UserError` naming the file and what to do. Frame order is kept: files in the
order given, folders in natural sort order ("2.jpg" before "10.jpg"), video frames in time order.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

from pano3d.errors import UserError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".heic", ".heif"}
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v"}
MIN_SIDE = 16
MAX_PIXELS = 100_000_000


@dataclass
class InputFrames:
    """Decoded frames. images: list of (H, W, 3) uint8 (sizes may differ); names: one per frame."""

    images: list[np.ndarray] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.images)


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def _to_rgb(img: Image.Image, path: Path) -> np.ndarray:
    """Convert any PIL mode to RGB uint8: 16-bit rescaled, alpha composited on white, CMYK / P / L."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        arr = np.asarray(img, dtype=np.float64)
        hi = 65535.0 if img.mode.startswith("I;16") else max(float(np.nanmax(arr)), 1.0)
        gray = np.clip(np.nan_to_num(arr) / hi * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.repeat(gray[..., None], 3, axis=-1)
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
        rgba = img.convert("RGBA")
        background = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return np.asarray(Image.alpha_composite(background, rgba).convert("RGB"))
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.asarray(img)


def load_image(path: str | Path) -> np.ndarray:
    """Read one image file -> (H, W, 3) uint8, EXIF orientation applied."""
    path = Path(path)
    if path.suffix.lower() in (".heic", ".heif"):
        try:
            import pillow_heif

            pillow_heif.register_heif_opener()
        except ImportError:
            raise UserError(
                f"{path}: HEIC images need the 'heic' extra: pip install 'pano3d[heic]'"
            ) from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as img:
                if img.width * img.height > MAX_PIXELS:
                    raise UserError(
                        f"{path}: image is {img.width}x{img.height}, larger than {MAX_PIXELS:,} pixels; "
                        "downscale it first"
                    )
                img.load()
                img = ImageOps.exif_transpose(img)
                rgb = _to_rgb(img, path)
    except UserError:
        raise
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except PermissionError:
        raise UserError(f"{path}: permission denied; check the file's permissions") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder, not an image") from None
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise UserError(f"{path}: image is too large to decode safely; downscale it first") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise UserError(f"{path}: not a readable image ({exc}); is the file truncated or corrupt?") from None
    if min(rgb.shape[:2]) < MIN_SIDE:
        raise UserError(
            f"{path}: image is {rgb.shape[1]}x{rgb.shape[0]} pixels; need at least {MIN_SIDE} px per side"
        )
    return np.ascontiguousarray(rgb)


def iter_video(
    path: str | Path, every: int = 1, fps: float | None = None, max_frames: int | None = None
) -> Iterator[tuple[str, np.ndarray]]:
    """Decode a video lazily with PyAV: (name, (H, W, 3) uint8) for every `every`-th frame, or
    resampled to `fps` frames per second. Errors before the first frame are UserErrors; later
    ones end the iteration (see `load_video`)."""
    path = Path(path)
    try:
        import av
    except ImportError:
        raise UserError(f"{path}: videos need the 'video' extra: pip install 'pano3d[video]'") from None
    if every < 1:
        raise UserError(f"--every must be >= 1, got {every}")
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise UserError(f"--fps must be a positive number of frames per second, got {fps}")
    count = 0
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise UserError(f"{path}: has no video stream")
            next_time = 0.0
            for index, frame in enumerate(container.decode(video=0)):
                if fps is not None:
                    t = float(frame.time) if frame.time is not None else index / 30.0
                    if t + 1e-6 < next_time:
                        continue
                    next_time += 1.0 / fps
                elif index % every:
                    continue
                yield f"{path.stem}_{index:06d}", frame.to_ndarray(format="rgb24")
                count += 1
                if max_frames is not None and count >= max_frames:
                    break
    except UserError:
        raise
    except Exception as exc:  # PyAV raises its own error types for every container problem
        if not count:
            raise UserError(f"{path}: cannot decode video ({type(exc).__name__}: {exc})") from None
        raise VideoStoppedError(str(exc)) from None


class VideoStoppedError(Exception):
    """A video stopped decoding after some frames (truncated file)."""


def load_video(
    path: str | Path, every: int = 1, fps: float | None = None, max_frames: int | None = None
) -> InputFrames:
    """Decode a whole video into memory (`iter_video`); a truncated file keeps its first frames."""
    path = Path(path)
    frames = InputFrames()
    try:
        for name, image in iter_video(path, every, fps, max_frames):
            frames.images.append(image)
            frames.names.append(name)
    except VideoStoppedError as exc:
        frames.notes.append(f"{path.name}: decoding stopped early ({exc}); kept {len(frames)} frames")
    if not frames.images:
        raise UserError(f"{path}: no decodable video frames")
    frames.notes.append(f"{path.name}: decoded {len(frames)} frames")
    return frames


def collect_inputs(
    inputs: list[str | Path], every: int = 1, fps: float | None = None, max_frames: int | None = None
) -> InputFrames:
    """Expand files / folders / videos into frames, in order. Raises UserError for bad inputs."""
    if not inputs:
        raise UserError("no input given: pass image files, a folder or a video")
    if every < 1:
        raise UserError(f"--every must be >= 1 (keep every k-th frame), got {every}")
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise UserError(f"--fps must be a positive number of frames per second, got {fps}")
    if max_frames is not None and max_frames < 1:
        raise UserError(f"--max-frames must be >= 1, got {max_frames}")
    out = InputFrames()
    for item in inputs:
        path = Path(item)
        if not path.exists():
            raise UserError(f"{path}: no such file or folder")
        if path.is_dir():
            for f in folder_images(path, every):
                out.images.append(load_image(f))
                out.names.append(f.stem)
        elif path.suffix.lower() in VIDEO_SUFFIXES:
            video = load_video(path, every=every, fps=fps)
            out.images += video.images
            out.names += video.names
            out.notes += video.notes
        else:
            out.images.append(load_image(path))
            out.names.append(path.stem)
        if max_frames is not None and len(out) > max_frames:
            out.notes.append(f"kept the first {max_frames} of {len(out)} frames (--max-frames)")
            del out.images[max_frames:]
            del out.names[max_frames:]
            break
    out.names = _unique_names(out.names)
    return out


def _unique_names(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    result = []
    for name in names:
        safe = re.sub(r"[^A-Za-z0-9._-]", "_", name) or "frame"
        count = seen.get(safe, 0)
        seen[safe] = count + 1
        result.append(safe if count == 0 else f"{safe}_{count}")
    return result


def folder_images(folder: Path, every: int = 1) -> list[Path]:
    """Every `every`-th image file of `folder`, in natural sort order; UserError when there is none."""
    files = sorted(
        (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()), key=_natural_key
    )
    if not files:
        raise UserError(f"{folder}: folder has no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    return files[::every]


def list_image_files(inputs: list[str | Path], every: int = 1) -> list[Path]:
    """Image paths of files / folders in the order `collect_inputs` uses, without decoding them."""
    if not inputs:
        raise UserError("no input given: pass image files or folders of images")
    if every < 1:
        raise UserError(f"--every must be >= 1 (keep every k-th frame), got {every}")
    paths: list[Path] = []
    for item in inputs:
        path = Path(item)
        if not path.exists():
            raise UserError(f"{path}: no such file or folder")
        if path.is_dir():
            paths += folder_images(path, every)
        elif path.suffix.lower() in VIDEO_SUFFIXES:
            raise UserError(f"{path}: --stream reads image files; extract the video's frames first")
        else:
            paths.append(path)
    return paths
