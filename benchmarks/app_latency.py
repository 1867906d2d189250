"""`pano3d app`: time from upload to the first 3D view, and how the page answers while a run works.

Starts `pano3d app --port 0` (default model, default settings) in a subprocess and drives it in
headless Chromium (playwright, the system's /usr/bin/chromium): uploads N photos of a procedural
scene, presses Reconstruct and waits for the embedded viewer to draw. Each repeat is a new run in
the same server (the first pays for the model load and, with precision auto, the one-off
precision probe unless cached). While a run works, a second tab opens the page and sends a query
(answered at once with "reconstruct some photos first": an event of another queue group), and
both latencies are recorded. Every row records the load average; the CPU flags go in the header.

    python benchmarks/app_latency.py --photos 8 --size 512x384 --repeats 2 \
        -o benchmarks/results/app_latency_avx2.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from pano3d.data.synth.generate import generate_scene, parse_size
from pano3d.utils.machine import machine_info

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu"]


def start_server(extra: list[str]) -> tuple[subprocess.Popen, str]:
    process = subprocess.Popen(
        [sys.executable, "-m", "pano3d", "app", "--port", "0", *extra],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    line = process.stdout.readline()
    if "serving on " not in line:
        process.kill()
        raise SystemExit(f"the app did not start: {line!r}")
    return process, line.split("serving on ")[1].split()[0]


def one_run(browser, url: str, photos: list[Path]) -> dict:
    page = browser.new_page(viewport={"width": 1280, "height": 1000})
    page.set_default_timeout(900_000)  # a loaded machine: every wait may be long
    page.goto(url)
    page.locator("#pano3d-status [data-seq]").wait_for()
    start = time.perf_counter()
    page.locator("#pano3d-upload input[type=file]").set_input_files([str(p) for p in photos])
    page.wait_for_function(f"document.querySelectorAll('#pano3d-upload tr.file').length === {len(photos)}")
    uploaded = time.perf_counter()
    before = int(page.locator("#pano3d-status [data-seq]").get_attribute("data-seq"))
    page.locator("#pano3d-run").click()
    clicked = time.perf_counter()

    # a second user meanwhile: open the page, send a query-group event
    other = browser.new_page()
    other.set_default_timeout(900_000)
    other.goto(url)
    other.locator("#pano3d-run").wait_for()
    second_page_s = time.perf_counter() - clicked
    busy = page.locator("#pano3d-status [data-kind=ok]").count() == 0  # still predicting?
    mark = time.perf_counter()
    other.locator("#pano3d-find").click()
    other.locator("#pano3d-query-status [data-kind=error]").wait_for()
    second_event_s = time.perf_counter() - mark
    other.close()

    seq = "Number(document.querySelector('#pano3d-status [data-seq]').dataset.seq)"
    page.wait_for_function(f"{seq} > {before}")
    status = page.locator("#pano3d-status [data-kind]").first
    if status.get_attribute("data-kind") != "ok":
        raise SystemExit(f"the run failed: {status.inner_text()}")
    done = time.perf_counter()
    page.frame_locator("#pano3d-frame").locator("body[data-ready='1']").wait_for(timeout=300_000)
    shown = time.perf_counter()
    row = {
        "upload_s": uploaded - start,
        "run_s": done - clicked,
        "viewer_s": shown - done,
        "upload_to_first_view_s": shown - start,
        "status": status.inner_text().splitlines()[0],
        "second_tab_page_load_s": second_page_s,
        "second_tab_event_s": second_event_s,
        "second_tab_measured_while_predicting": busy,
        "load_average": os.getloadavg(),
    }
    page.close()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--photos", type=int, default=8)
    parser.add_argument("--size", default="512x384", help="photo size WxH (default 512x384)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--app-arg", action="append", default=[], help="extra `pano3d app` argument")
    parser.add_argument("-o", "--output", help="JSON file for the rows")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="pano3d-app-bench-") as tmp:
        scene = generate_scene(3_000_017, frames=args.photos, size=parse_size(args.size))
        photos = []
        for i, image in enumerate(scene.images):
            photos.append(Path(tmp) / f"photo_{i}.jpg")
            Image.fromarray(image).save(photos[-1], quality=92)
        process, url = start_server(args.app_arg)
        rows = []
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                for repeat in range(args.repeats):
                    rows.append(one_run(browser, url, photos))
                    print(json.dumps({"repeat": repeat, **rows[-1]}), flush=True)
                browser.close()
        finally:
            process.terminate()
            process.wait(timeout=30)
    record = {"machine": machine_info(), "photos": args.photos, "size": args.size, "rows": rows}
    if args.output:
        Path(args.output).write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
