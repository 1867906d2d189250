"""Helpers of the `pano3d app` tests: the server as a subprocess, test inputs, the browser.

`AppServer` runs `python -m pano3d app --port 0` with a sitecustomize that records every outbound
connection to a non-loopback address (the app must make none), and TMPDIR pointing into the
test's folder (so its session folders can be watched).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from support.browser_check import require_browser

CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu"]

_GUARD = """
import os, socket
_LOG = os.environ["PANO3D_TEST_CONNECT_LOG"]
_connect, _connect_ex = socket.socket.connect, socket.socket.connect_ex

def _note(sock, address):
    if sock.family in (socket.AF_INET, socket.AF_INET6):
        host = str(address[0])
        if not (host.startswith("127.") or host in ("::1", "localhost", "::ffff:127.0.0.1")):
            with open(_LOG, "a") as log:
                log.write(f"{host}:{address[1]}\\n")

def connect(self, address):
    _note(self, address)
    return _connect(self, address)

def connect_ex(self, address):
    _note(self, address)
    return _connect_ex(self, address)

socket.socket.connect, socket.socket.connect_ex = connect, connect_ex
"""


def browser_or_skip():
    """Playwright's sync API; skips when Chromium, playwright or gradio is missing, except under CI."""
    require_browser(
        {"playwright": "pip install -e '.[dev]'", "gradio": "pip install -e '.[app]'"}, "app"
    )
    from playwright.sync_api import sync_playwright

    return sync_playwright


class AppServer:
    """`pano3d app` in a subprocess; `url` once it serves. Stops with SIGINT (as Ctrl-C would)."""

    def __init__(self, root: Path, *args: str) -> None:
        self.root = root
        self.tmp = root / "tmp"
        self.tmp.mkdir(parents=True)
        guard = root / "guard"
        guard.mkdir()
        (guard / "sitecustomize.py").write_text(_GUARD)
        self.connect_log = root / "connections.log"
        self.connect_log.touch()
        src = Path(__file__).resolve().parents[2] / "src"
        env = dict(
            os.environ,
            TMPDIR=str(self.tmp),
            PYTHONPATH=os.pathsep.join([str(guard), str(src), os.environ.get("PYTHONPATH", "")]),
            PANO3D_TEST_CONNECT_LOG=str(self.connect_log),
            PYTHONUNBUFFERED="1",
            GRADIO_HEARTBEAT_INTERVAL="1",  # a closed tab is noticed within a second (default 15 s)
        )
        env.pop("GRADIO_ANALYTICS_ENABLED", None)  # the app must turn analytics off by itself
        self.log = (root / "server.log").open("w+")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "pano3d", "app", "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env=env,
            start_new_session=True,
        )
        self.url = ""

    def wait_ready(self, timeout: float = 90.0) -> str:
        """Wait for the 'serving on URL' line (the server starts while the test prepares)."""
        line = self._read_line(timeout)
        if "serving on " not in line:
            self.stop()
            raise RuntimeError(f"the app did not start: {line!r}; log: {self.server_log()}")
        self.url = line.split("serving on ")[1].split()[0]
        return self.url

    def _read_line(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        os.set_blocking(self.process.stdout.fileno(), False)
        buffer = ""
        while time.monotonic() < deadline:
            chunk = self.process.stdout.readline()
            buffer += chunk or ""
            if buffer.endswith("\n"):
                return buffer
            if self.process.poll() is not None:
                return buffer + (self.process.stdout.read() or "")
            time.sleep(0.05)
        return buffer

    def server_log(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return (self.root / "server.log").read_text()

    def session_folders(self) -> list[Path]:
        return [p for root in self.tmp.glob("pano3d-app-*") for p in root.iterdir() if p.name != "gradio"]

    def outbound_connections(self) -> list[str]:
        return self.connect_log.read_text().split()

    def stop(self, timeout: float = 20.0) -> int:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGINT)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self.log.close()
        return self.process.returncode


def write_photos(folder: Path, count: int = 4, size: tuple[int, int] = (256, 192)) -> list[Path]:
    """`count` views of one procedural scene (`pano3d synth`'s generator) as JPEG files."""
    from pano3d.data.synth.generate import generate_scene

    folder.mkdir(parents=True, exist_ok=True)
    scene = generate_scene(3_000_017, frames=count, size=size)
    paths = []
    for i, image in enumerate(scene.images):
        path = folder / f"view_{i}.jpg"
        Image.fromarray(image).save(path, quality=92)
        paths.append(path)
    return paths


def write_bad_inputs(folder: Path) -> dict[str, Path]:
    """The bad uploads of issue 32: not an image, a truncated video, an empty video (zero frames),
    a 20000 x 20000 photo (a 1-bit PNG: a few hundred kB on disk)."""
    import av

    folder.mkdir(parents=True, exist_ok=True)
    not_image = folder / "holiday.jpg"
    not_image.write_text("this is a text file, not a JPEG\n")
    video = folder / "walk.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(10):
            frame = np.full((48, 64, 3), 20 * i, np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    truncated = folder / "truncated.mp4"
    truncated.write_bytes(video.read_bytes()[:64])
    empty = folder / "empty.mp4"
    empty.write_bytes(b"")
    huge = folder / "panorama.png"
    huge.write_bytes(blank_png(20_000, 20_000))
    return {"not_image": not_image, "truncated": truncated, "empty": empty, "huge": huge, "video": video}


def blank_png(width: int, height: int) -> bytes:
    """A valid black 1-bit PNG, written directly (PIL takes seconds for 20000 x 20000)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    row = b"\x00" * (1 + (width + 7) // 8)  # filter byte "none", then the packed bits
    packer = zlib.compressobj(1)
    body = b"".join(packer.compress(row) for _ in range(height)) + packer.flush()
    header = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def save_screenshot(target, name: str) -> None:
    """With PANO3D_APP_SCREENSHOTS=DIR, a screenshot of `target` (a page or a locator) as
    DIR/<name>.png, reduced to 128 colours to keep docs/ small; otherwise nothing."""
    folder = os.environ.get("PANO3D_APP_SCREENSHOTS")
    if not folder:
        return
    import io

    whole = {"full_page": True} if hasattr(target, "goto") else {}  # a page: all of it, not the viewport
    shot = Image.open(io.BytesIO(target.screenshot(timeout=120_000, **whole))).convert("RGB")
    Path(folder).mkdir(parents=True, exist_ok=True)
    shot.quantize(128, method=Image.Quantize.MEDIANCUT).save(Path(folder) / f"{name}.png", optimize=True)
