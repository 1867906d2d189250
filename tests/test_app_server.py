"""End to end: `pano3d app` in a subprocess, driven in headless Chromium with playwright.

Bad uploads first (each a message in the page, the server keeps serving), then 4 photos with the
shipped model: the 3D view draws points, a text query recolours them by relevance, the zip opens.
The page and the server make no connection outside 127.0.0.1. Closing the tab removes its session
folder; stopping the server removes the rest.
"""

from __future__ import annotations

import time
import urllib.error
import urllib.request
import zipfile

import pytest

from support.app_support import (
    CHROMIUM_ARGS,
    AppServer,
    browser_or_skip,
    save_screenshot,
    write_bad_inputs,
    write_photos,
)
from support.browser_check import CHROMIUM

pytestmark = [pytest.mark.chromium, pytest.mark.slow]

# pixels of the canvas that differ from the viewer's background (0x15, 0x17, 0x1c), and those
# coloured like relevance (the viewer blends grey (60, 60, 60) to green (40, 230, 60))
CANVAS_STATS = """() => {
  const c = document.querySelector('#view canvas');
  const g = c.getContext('webgl2') || c.getContext('webgl');
  const px = new Uint8Array(c.width * c.height * 4);
  g.readPixels(0, 0, c.width, c.height, g.RGBA, g.UNSIGNED_BYTE, px);
  let painted = 0, green = 0;
  for (let i = 0; i < px.length; i += 4) {
    const r = px[i], gr = px[i + 1], b = px[i + 2];
    if (Math.abs(r - 0x15) + Math.abs(gr - 0x17) + Math.abs(b - 0x1c) > 30) painted++;
    if (gr > r + 40 && gr > b + 40) green++;
  }
  return {painted, green};
}"""


def _seq(page, selector: str) -> int:
    return int(page.evaluate(f"document.querySelector('{selector} [data-seq]')?.dataset.seq ?? '0'"))


def _status(page, selector: str, before: int, timeout: float = 120_000) -> tuple[str, str]:
    """Wait for a new message in the box `selector` (data-seq above `before`) -> (kind, text)."""
    page.wait_for_function(
        f"Number(document.querySelector('{selector} [data-seq]')?.dataset.seq ?? 0) > {before}",
        timeout=timeout,
    )
    box = page.locator(f"{selector} [data-kind]").first
    return box.get_attribute("data-kind"), box.inner_text()


def _click_and_wait(page, button: str, selector: str, timeout: float = 120_000) -> tuple[str, str]:
    before = _seq(page, selector)
    page.locator(button).click(no_wait_after=True)  # the 3D view's iframe may be navigating
    return _status(page, selector, before, timeout)


def _reconstruct(page, files, timeout: float = 120_000) -> tuple[str, str]:
    if page.locator("#pano3d-upload tr.file").count():  # the files of the run before
        page.locator("#pano3d-upload button[aria-label='Clear']").first.click()
        page.wait_for_function("document.querySelectorAll('#pano3d-upload tr.file').length === 0")
    page.locator("#pano3d-upload input[type=file]").set_input_files([str(f) for f in files])
    page.wait_for_function(
        f"document.querySelectorAll('#pano3d-upload tr.file').length === {len(files)}", timeout=30_000
    )
    return _click_and_wait(page, "#pano3d-run", "#pano3d-status", timeout)


def test_app_end_to_end_in_headless_chromium(tmp_path):
    sync_playwright = browser_or_skip()
    began = time.monotonic()
    server = AppServer(tmp_path / "server", "--max-files", "8", "--max-file-mb", "20")
    try:
        photos = write_photos(tmp_path / "photos")  # while the server starts
        bad = write_bad_inputs(tmp_path / "bad")
        server.wait_ready()
        print(f"server ready after {time.monotonic() - began:.1f} s")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 1000}, accept_downloads=True)
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(server.url)
            page.locator("#pano3d-status [data-seq]").wait_for(timeout=30_000)
            assert "Up to 8 files, 20 MB each" in page.locator("#pano3d-limits").inner_text()

            # no file at all, then the bad uploads of issue 32: each a message, the server goes on
            kind, text = _click_and_wait(page, "#pano3d-run", "#pano3d-status", 30_000)
            assert kind == "error" and "no file uploaded" in text
            expected = {
                "not_image": "not a readable image",
                "truncated": "cannot decode video",
                "empty": "empty",
                "huge": "400 megapixels; the limit is 50",
            }
            for name, words in expected.items():
                kind, text = _reconstruct(page, [bad[name]])
                assert kind == "error" and words in text and bad[name].name in text, (name, text)
                if name == "huge":
                    save_screenshot(page.locator("#pano3d-status"), "app_error")

            print(f"bad uploads done after {time.monotonic() - began:.1f} s")
            # a good run: 4 photos with the shipped model
            start = time.monotonic()
            page.locator("#pano3d-precision").get_by_label("fp32").check()
            page.locator("#pano3d-settings").get_by_text("Settings").click()
            page.locator("#pano3d-resolution input").fill("128")  # the shipped model at a small size
            kind, text = _reconstruct(page, photos)
            assert kind == "ok", text + server.server_log()
            assert text.startswith("4 frames at ")
            print(text)
            frame = page.frame_locator("#pano3d-frame")
            frame.locator("body[data-ready='1']").wait_for(timeout=60_000)
            save_screenshot(page, "app_page")
            seconds_to_view = time.monotonic() - start
            shown = int(frame.locator("body").get_attribute("data-shown"))
            assert shown > 10_000
            stats = page.frame(url=lambda u: "viewer.html" in u).evaluate(CANVAS_STATS)
            assert stats["painted"] > 2000, stats
            save_screenshot(page.locator("#pano3d-segments"), "app_segments")
            table = page.locator("#pano3d-segments").inner_text().split()
            assert table.count("thing") + table.count("stuff") >= 2, table
            page.get_by_role("tab", name="Frames").click(no_wait_after=True)
            assert page.locator("#pano3d-overlays img").count() == 4
            save_screenshot(page.locator("#pano3d-overlays"), "app_frames")

            # the viewer's filters: the confidence slider and a hidden class reduce the cloud
            viewer = page.frame(url=lambda u: "viewer.html" in u)
            assert (
                viewer.evaluate("(window.pano3dSetMinConfidence(128), Number(document.body.dataset.shown))")
                < shown
            )
            viewer.evaluate("(window.pano3dSetMode('instance'), window.pano3dSetMinConfidence(0))")
            save_screenshot(page.locator("#pano3d-viewer"), "app_view_instance")
            first_class = viewer.evaluate(
                "JSON.parse(document.getElementById('pano3d-data').textContent).present_classes[0]"
            )
            assert viewer.evaluate(f"window.pano3dToggleClass({first_class})") < shown

            print(f"first view after {time.monotonic() - began:.1f} s")
            # an open-vocabulary query recolours the cloud by relevance and ranks segments
            page.locator("#pano3d-query textarea").fill("chair")
            kind, text = _click_and_wait(page, "#pano3d-find", "#pano3d-query-status", 60_000)
            assert kind == "info" and "\u201cchair\u201d: max relevance" in text, text
            frame.locator("body[data-mode='query:0'][data-ready='1']").wait_for(timeout=60_000)
            viewer = page.frame(url=lambda u: "viewer.html" in u)
            assert "Relevance" in viewer.locator("#legend").inner_text()
            stats = viewer.evaluate(CANVAS_STATS)
            assert stats["green"] > 100, stats
            save_screenshot(page.locator("#pano3d-viewer"), "app_query_view")
            save_screenshot(page.locator("#pano3d-query-table"), "app_query_segments")
            ranked = page.locator("#pano3d-query-table").inner_text()
            assert "relevance" in ranked and any(c in ranked for c in ("chair", "table", "wall", "floor")), (
                ranked
            )
            page.get_by_role("tab", name="Relevance").click(no_wait_after=True)
            assert page.locator("#pano3d-relevance img").count() == 4
            save_screenshot(page.locator("#pano3d-relevance"), "app_relevance")

            print(f"query done after {time.monotonic() - began:.1f} s")
            # the whole output folder as a zip
            with page.expect_download() as download:
                page.locator("#pano3d-zip").click()
            path = tmp_path / "result.zip"
            download.value.save_as(path)
            with zipfile.ZipFile(path) as archive:
                assert archive.testzip() is None
                names = set(archive.namelist())
            for name in (
                "viewer.html",
                "points.ply",
                "predictions.npz",
                "segments.json",
                "query/relevance.npz",
            ):
                assert f"pano3d_result/{name}" in names
            assert any(n.startswith("pano3d_result/overlay/") for n in names)

            # offline: every request of the page went to the app itself
            outside = [
                u for u in requests if not u.startswith(server.url) and not u.startswith(("data:", "blob:"))
            ]
            assert outside == []
            assert len(server.session_folders()) == 1
            page.close()  # the tab closes: its session folder goes
            deadline = time.monotonic() + 40
            while server.session_folders() and time.monotonic() < deadline:
                time.sleep(0.5)
            assert server.session_folders() == []
            print(f"session folder removed {40 - (deadline - time.monotonic()):.1f} s after the tab closed")
            with urllib.request.urlopen(server.url, timeout=10) as response:  # still serving
                assert response.status == 200
            for token in ("x" * 22, "no%20such%20token"):  # an unknown or a closed session's token: nothing
                with pytest.raises(urllib.error.HTTPError) as error:
                    urllib.request.urlopen(f"{server.url}pano3d/{token}/viewer.html", timeout=10)
                assert error.value.code == 404
            browser.close()
        assert server.outbound_connections() == []
        print(f"upload to first 3D view (4 photos, 256x192): {seconds_to_view:.1f} s")
    finally:
        code = server.stop()
    assert code in (0, 130), server.server_log()  # 130: "interrupted", as after Ctrl-C
    assert list(server.tmp.iterdir()) == []  # the sessions' root, gradio's cache with it, is gone
