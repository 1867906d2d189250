import re

import numpy as np
import pytest

from pano3d.export.html_viewer import QueryRelevance, script_json, viewer_html
from pano3d.export.pointcloud import point_cloud
from support.browser_check import require_browser
from support.export_support import make_prediction

EVIL_CLASS = "<script>alert(1)</script>"
EVIL_FRAME = '"><img src=x onerror=alert(2)>'
EVIL_QUERY = "</script><script>alert(3)</script>"


def _evil_page() -> str:
    pred = make_prediction(
        class_names=["floor", EVIL_CLASS, "table & co"], frame_names=[EVIL_FRAME, "b", "c"]
    )
    cloud = point_cloud(pred, 1.5)
    relevance = QueryRelevance(EVIL_QUERY, np.linspace(0.0, 2.0, len(cloud)))
    return viewer_html(pred, cloud, title=EVIL_CLASS, queries=[relevance])


def test_data_strings_are_escaped_in_the_html():
    page = _evil_page()
    assert "<script>alert" not in page and "<img" not in page and "</script><script>" not in page
    assert page.count("<script") == 3 and page.count("</script>") == 3
    assert "<title>&lt;script&gt;alert(1)&lt;/script&gt;</title>" in page
    assert "\\u003cscript\\u003ealert(1)\\u003c/script\\u003e" in page
    assert not re.search(r"https?://(?!www\.w3\.org/)", page)  # no remote resource (an XML namespace is fine)


def test_script_json_has_no_markup_characters():
    text = script_json({"a": "<>&\u2028", "b": ["</script>"]})
    assert not set("<>&") & set(text)


def _chromium_or_skip():
    """A started headless Chromium; skips when it (or websocket-client) is missing, except under CI."""
    require_browser({"websocket": "pip install websocket-client"}, "viewer")
    from support.chromium_support import Chromium

    return Chromium()


@pytest.mark.chromium
def test_viewer_renders_offline_in_headless_chromium(tmp_path):
    page_path = tmp_path / "viewer.html"
    page_path.write_text(_evil_page(), encoding="utf-8")
    url = page_path.as_uri()
    with _chromium_or_skip() as browser:
        browser.open(url)
        # the canvas draws something: many pixels differ from the background colour
        canvas = browser.evaluate(
            "(() => { const c = document.querySelector('#view canvas'); const g = c.getContext('webgl2') ||"
            " c.getContext('webgl'); const px = new Uint8Array(c.width * c.height * 4);"
            " g.readPixels(0, 0, c.width, c.height, g.RGBA, g.UNSIGNED_BYTE, px); let n = 0;"
            " for (let i = 0; i < px.length; i += 4) if (Math.abs(px[i] - 0x15) + Math.abs(px[i + 1] - 0x17)"
            " + Math.abs(px[i + 2] - 0x1c) > 30) n++; return [c.width, c.height, n]; })()"
        )
        width, height, painted = canvas
        assert width > 100 and height > 100 and painted > 500
        shot = np.asarray(browser.screenshot()).astype(int)
        assert shot.std() > 10
        # legend in the DOM, data strings shown literally, nothing injected
        legend = browser.evaluate(
            "Array.from(document.querySelectorAll('#legend .legend-row')).map(r => r.textContent)"
        )
        assert EVIL_CLASS in legend and "table & co" in legend
        assert browser.evaluate("document.querySelectorAll('script').length") == 3
        assert browser.evaluate("document.querySelectorAll('img').length") == 0
        assert browser.evaluate("document.title") == EVIL_CLASS
        modes = browser.evaluate(
            "Array.from(document.querySelectorAll('#mode option')).map(o => o.textContent)"
        )
        assert modes == ["RGB", "Semantic", "Instance", "Confidence", "Query: " + EVIL_QUERY]
        for mode in ("semantic", "instance", "confidence", "query:0"):
            browser.evaluate(f"window.pano3dSetMode('{mode}')")
        instance_rows = browser.evaluate(
            "(window.pano3dSetMode('instance'), document.querySelectorAll('#legend .legend-row').length)"
        )
        assert instance_rows == 4  # three segments and "no segment"
        # click-to-inspect: the centre of the canvas hits a point
        browser.evaluate("window.pano3dSetMode('rgb')")
        info = browser.evaluate("(window.pano3dInspect(0), document.getElementById('info').textContent)")
        assert "Class: " in info and "Confidence: " in info and "Instance: " in info
        cx, cy = width // 2, height // 2
        for kind in ("mousePressed", "mouseReleased"):
            browser.call("Input.dispatchMouseEvent", type=kind, x=cx, y=cy, button="left", clickCount=1)
        clicked = browser.evaluate("document.getElementById('info').textContent")
        assert clicked.startswith("Class: ") or clicked == "No point here."
        browser.evaluate("1")  # flush pending events
        requests = browser.requested_urls()
        assert requests, "Network.requestWillBeSent never fired: the network log is not working"
        offline = [u for u in requests if u != url and not u.startswith(("data:", "blob:"))]
        assert offline == []
        assert browser.problems() == []
        # a page without any point (everything below the confidence threshold) loads cleanly too
        empty_path = tmp_path / "empty.html"
        pred = make_prediction()
        empty_path.write_text(viewer_html(pred, point_cloud(pred, 1e9)), encoding="utf-8")
        browser.open(empty_path.as_uri())
        assert browser.evaluate("document.getElementById('stats').textContent").startswith("0 points")
        browser.evaluate("(window.pano3dSetMode('confidence'), window.pano3dSetMode('instance'), 1)")
        assert browser.problems() == []


@pytest.mark.chromium
def test_viewer_filters_by_confidence_class_and_segment(tmp_path):
    pred = make_prediction()
    cloud = point_cloud(pred, 1.0)
    relevance = QueryRelevance("chair", np.linspace(0.0, 1.0, len(cloud)))
    page_path = tmp_path / "viewer.html"
    page_path.write_text(viewer_html(pred, cloud, queries=[relevance]), encoding="utf-8")
    total = len(cloud)
    with _chromium_or_skip() as browser:
        browser.open(page_path.as_uri() + "#mode=query:0")  # the app opens a new query this way
        assert browser.evaluate("document.body.dataset.mode") == "query:0"
        assert int(browser.evaluate("document.body.dataset.shown")) == total
        # the slider hides the least confident points (its index is log-scaled between 2nd / 98th pct)
        shown = browser.evaluate("(window.pano3dSetMinConfidence(200), Number(document.body.dataset.shown))")
        assert 0 < shown < total
        assert browser.evaluate("document.getElementById('stats').textContent").startswith(f"{shown:,} of ")
        browser.evaluate("window.pano3dSetMinConfidence(0)")
        # a hidden class / segment removes exactly its points
        chair = int((cloud.semantic == 1).sum())
        assert browser.evaluate("window.pano3dToggleClass(1)") == total - chair
        assert browser.evaluate("window.pano3dToggleClass(1)") == total
        table = int((cloud.instance == 3).sum())
        assert browser.evaluate("window.pano3dToggleSegment(3)") == total - table
        # clicking a legend row toggles its segment too; hidden rows are marked
        browser.evaluate("window.pano3dSetMode('instance')")
        rows = "Array.from(document.querySelectorAll('#legend .legend-row'))"
        hidden = browser.evaluate(f"{rows}.filter(r => r.matches('.hidden')).map(r => r.textContent)")
        assert hidden == ["#3 table"]
        after = browser.evaluate(f"({rows}[0].click(), Number(document.body.dataset.shown))")
        assert after == total - table - int((cloud.instance == 1).sum())
        # cameras on / off
        browser.evaluate("document.getElementById('show-cameras').click()")
        assert browser.evaluate("document.getElementById('show-cameras').checked") is False
        assert browser.problems() == []


def test_viewer_file_embeds_query_relevance(tmp_path):
    import json

    from pano3d.export.writer import ExportOptions, write_viewer_file

    pred = make_prediction()
    texts = np.random.default_rng(2).normal(size=(2, 8)).astype(np.float32)
    options = ExportOptions(query_texts=["a chair", "lamp"], query_text_embeddings=texts)
    path = write_viewer_file(pred, tmp_path / "viewer.html", options)
    assert [p.name for p in tmp_path.iterdir()] == ["viewer.html"]
    page = path.read_text()
    block = page.split('<script type="application/json" id="pano3d-data">')[1].split("</script>")[0]
    document = json.loads(block)
    assert [q["text"] for q in document["queries"]] == ["a chair", "lamp"]
    assert document["queries"][0]["values"] != document["queries"][1]["values"]
    assert document["count"] == len(point_cloud(pred, 1.5))


def _prediction_with_strays():
    pred = make_prediction()
    pred.points = pred.points.copy()
    pred.points[:, 2::16, 10::16] *= 3000.0  # a few points kilometres away (issue 15)
    return pred


def test_viewer_frames_the_cloud_not_its_strays():
    from pano3d.export.html_viewer import viewer_document

    pred = _prediction_with_strays()
    document = viewer_document(pred, point_cloud(pred, 1.0), "t", [])
    xyz = point_cloud(make_prediction(), 1.0).xyz
    radius = np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1).max()
    assert document["framing"]["radius"] <= radius
    np.testing.assert_allclose(document["framing"]["center"], np.median(xyz, axis=0), atol=0.2)


@pytest.mark.chromium
def test_first_frame_shows_the_cloud_despite_strays(tmp_path):
    page = tmp_path / "viewer.html"
    pred = _prediction_with_strays()
    page.write_text(viewer_html(pred, point_cloud(pred, 1.0)), encoding="utf-8")
    with _chromium_or_skip() as browser:
        browser.open(page.as_uri())
        shot = np.asarray(browser.screenshot().convert("RGB")).astype(int)
        height, width = shot.shape[:2]
        band = shot[height // 4 : height * 3 // 4]  # between the panels
        rows, cols = np.nonzero(np.abs(band - [0x15, 0x17, 0x1C]).sum(axis=-1) > 30)
        assert len(cols) > 500
        spread = np.percentile(cols, 95) - np.percentile(cols, 5)
        assert spread > 0.3 * width, spread  # framed on the bounding sphere, the cloud was a dot
