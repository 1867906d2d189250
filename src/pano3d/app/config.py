"""The settings of one `pano3d app` server: where it listens, which models it offers, its limits."""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path

from pano3d.errors import UserError

MiB = 1024 * 1024


@dataclass
class AppConfig:
    """host / port: where the server listens (127.0.0.1 unless told otherwise; port 0 = any free
    port). models: the model folders or shipped names the page offers, the first is the default.
    Upload limits: at most `max_files` files, each at most `max_file_mb` MiB, `max_total_mb` MiB in
    all, photos of at most `max_photo_megapixels` MP, and at most `max_frames` frames per run.
    Sessions: a browser tab's files live in their own temporary folder, removed when the tab closes,
    after `session_ttl_s` idle seconds, or when more than `max_sessions` tabs are open (the least
    recently used goes first). At most `queue_size` runs wait in the queue; one runs at a time.
    """

    host: str = "127.0.0.1"
    port: int = 7860
    models: list[str] = field(default_factory=lambda: ["pano3d-synth-small"])
    device: str = "cpu"
    precision: str = "auto"
    max_files: int = 64
    max_file_mb: int = 200
    max_total_mb: int = 500
    max_photo_megapixels: float = 50.0
    max_frames: int = 200
    default_max_frames: int = 32
    max_sessions: int = 8
    session_ttl_s: float = 3600.0
    queue_size: int = 16
    max_classes: int = 200

    def validate(self) -> None:
        if not 0 <= self.port <= 65535:
            raise UserError(f"--port must be between 0 and 65535, got {self.port}")
        if not self.models:
            raise UserError("give at least one --model")
        for name in ("max_files", "max_file_mb", "max_total_mb", "max_frames", "max_sessions", "queue_size"):
            if getattr(self, name) < 1:
                raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        if not self.max_photo_megapixels > 0:
            raise UserError(f"max photo size must be positive, got {self.max_photo_megapixels} MP")
        self.default_max_frames = min(self.default_max_frames, self.max_frames)

    @property
    def is_local(self) -> bool:
        """Whether the server listens on the loopback interface only."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def limits_text(self) -> str:
        """The upload limits as the page shows them."""
        sizes = f"{self.max_file_mb} MB each and {self.max_total_mb} MB in all"
        return (
            f"Up to {self.max_files} files, {sizes}; photos up to {self.max_photo_megapixels:g} megapixels; "
            f"at most {self.max_frames} frames per run."
        )


def offline_environment(cache_dir: Path | None = None) -> None:
    """Environment of the app's process: no gradio telemetry, no hub access, and (given) gradio's
    cache folder. Set before gradio is imported (`pano3d app` does) and again once the cache exists."""
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    if cache_dir is not None:
        os.environ["GRADIO_TEMP_DIR"] = str(cache_dir)
