"""The page of `pano3d app` (gradio Blocks) and its event handlers.

Left: uploads (with the limits), video sampling, model, keyframes, precision, classes, Reconstruct.
Right: the 3D view (our own viewer.html in an iframe, served by `pano3d.app.server`), a query box,
and tabs for the segments table, the per-frame overlays, the relevance images and the download.
Every handler turns a `UserError` into a message in the page; anything else is logged and shown
as an internal error. The server keeps serving in both cases.
"""

from __future__ import annotations

import html
import itertools
import logging
from pathlib import Path

import gradio as gr

from pano3d.app.config import AppConfig
from pano3d.app.models import ModelCache
from pano3d.app.query import run_query
from pano3d.app.reconstruct import PRECISIONS, RunSettings, reconstruct
from pano3d.app.results import SEGMENT_COLUMNS, frame_images, segment_rows
from pano3d.app.sessions import Session, SessionStore
from pano3d.app.uploads import ACCEPTED_SUFFIXES
from pano3d.classes.class_set import BUILTIN_NAMES
from pano3d.errors import UserError

logger = logging.getLogger("pano3d.app")
_SEQUENCE = itertools.count(1)
PROGRESS = gr.Progress(track_tqdm=True)  # gradio's marker: a progress bar over the outputs, fed by tqdm too

MODEL_CLASSES = "the model's own classes"
QUERY_COLUMNS = ["id", "class", "relevance", "score", "pixels"]
CSS = """
#pano3d-status .pano3d-error { background: #fde8e8; color: #7a1010; border: 1px solid #f5b5b5; }
#pano3d-status .pano3d-ok { background: #e8f5e9; color: #10451a; border: 1px solid #b5dfb9; }
#pano3d-status .pano3d-info { background: #eef2f7; color: #1d2a3a; border: 1px solid #cfd8e3; }
#pano3d-status div, #pano3d-query-status div { padding: 8px 10px; border-radius: 6px; }
#pano3d-viewer-placeholder { height: 560px; display: flex; align-items: center; justify-content: center;
  background: #15171c; color: #9aa3b2; border-radius: 8px; }
"""


def message(kind: str, text: str, notes: list[str] | None = None) -> str:
    """A status box: kind 'ok' | 'error' | 'info'; every string is HTML-escaped. data-seq grows
    with every message, so that a repeated message is still a new one (for the page's tests)."""
    items = "".join(f"<li>{html.escape(n)}</li>" for n in notes or [])
    extra = f"<details><summary>notes ({len(notes)})</summary><ul>{items}</ul></details>" if items else ""
    return (
        f'<div class="pano3d-{kind}" data-kind="{kind}" data-seq="{next(_SEQUENCE)}">'
        f"{html.escape(text)}{extra}</div>"
    )


def viewer_frame(session: Session | None, mode: str = "rgb") -> str:
    """The iframe of the session's viewer.html (cache-busted by version), or a placeholder."""
    if session is None or not session.has_result():
        return '<div id="pano3d-viewer-placeholder">Upload photos or a video and press Reconstruct.</div>'
    src = f"pano3d/{session.token}/viewer.html?v={session.version}#mode={mode}"
    return (
        f'<iframe id="pano3d-frame" title="3D view" src="{html.escape(src)}" '
        'style="width:100%;height:560px;border:0;border-radius:8px"></iframe>'
    )


def download_link(session: Session) -> str:
    href = html.escape(f"pano3d/{session.token}/pano3d_result.zip")
    return (
        f'<a id="pano3d-zip" href="{href}" download="pano3d_result.zip">Download the whole output folder '
        "(zip: point cloud, label maps, overlays, COLMAP, GLB, viewer, queries)</a>"
    )


def _int_or_none(value) -> int | None:
    return None if value in (None, "", 0) else int(value)


def build_blocks(config: AppConfig, choices: list[tuple[str, str]], store: SessionStore) -> gr.Blocks:
    """The page. choices: (label, model name) of the offered models, the first is the default."""
    models = ModelCache()
    allowed = {name for _, name in choices}

    def run(files, model, precision, keyframes, resolution, every, max_frames, classes, custom,
            request: gr.Request, progress=PROGRESS):  # fmt: skip
        session = store.get(request.session_hash)
        unchanged = [gr.skip()] * 7
        if not session.busy.acquire(blocking=False):
            return [message("error", "this tab is already running a reconstruction; wait for it")] + unchanged
        try:
            settings = RunSettings(
                model=model,
                precision=precision,
                keyframes=int(keyframes),
                resolution=_int_or_none(resolution),
                every=int(every or 1),
                max_frames=_int_or_none(max_frames),
                classes=None if classes in (None, MODEL_CLASSES) else classes,
                custom_classes=custom or "",
            )
            uploads = [(path, path.name) for path in map(_as_path, files or [])]
            result = reconstruct(
                session, uploads, settings, config, models, allowed, lambda f, text: progress(f, desc=text)
            )
        except UserError as exc:
            return [message("error", str(exc))] + unchanged
        except Exception as exc:  # an internal error: logged, shown, and the server goes on
            logger.exception("pano3d app: reconstruction failed")
            return [message("error", f"internal error: {type(exc).__name__}: {exc}")] + unchanged
        finally:
            session.busy.release()
        return [
            message("ok", result.summary(), result.notes),
            viewer_frame(session),
            segment_rows(session.result_dir),
            frame_images(session.result_dir / "overlay"),
            download_link(session),
            "",
            [],
            [],
        ]

    def query(text, request: gr.Request):
        session = store.get(request.session_hash)
        unchanged = [gr.skip()] * 3
        if not session.busy.acquire(blocking=False):
            return [
                message("error", "a reconstruction is running in this tab; query when it is done")
            ] + unchanged
        try:
            found = run_query(session, text)
        except UserError as exc:
            return [message("error", str(exc))] + unchanged
        except Exception as exc:
            logger.exception("pano3d app: query failed")
            return [message("error", f"internal error: {type(exc).__name__}: {exc}")] + unchanged
        finally:
            session.busy.release()
        frames = ", ".join(f"{name} ({value:.2f})" for name, value in found.frames)
        summary = (
            f"\u201c{found.text}\u201d: max relevance {found.top:.2f}, {found.share:.1%} of the points above "
            f"half of it; top frames: {frames}"
        )
        rows = [
            [s.id, s.class_name, round(s.relevance, 4), round(s.score, 3), s.pixels] for s in found.segments
        ]
        images = frame_images(session.result_dir / "query" / found.overlay_folder)
        return [message("info", summary), viewer_frame(session, f"query:{found.mode_index}"), rows, images]

    def close(request: gr.Request):
        store.close(request.session_hash)

    with gr.Blocks(title="pano3d", analytics_enabled=False) as demo:
        gr.Markdown(
            "## pano3d: 3D reconstruction and 3D panoptic segmentation\n"
            "Upload photos of a scene or one video, press **Reconstruct**, then explore the 3D view "
            "and ask for anything in it by text."
        )
        with gr.Row():
            with gr.Column(scale=1, min_width=320):
                files = gr.File(
                    label="Photos or a video",
                    file_count="multiple",
                    file_types=list(ACCEPTED_SUFFIXES),
                    type="filepath",
                    elem_id="pano3d-upload",
                )
                gr.Markdown(config.limits_text(), elem_id="pano3d-limits")
                with gr.Accordion("Video sampling", open=False):
                    every = gr.Number(1, label="keep every k-th video frame", precision=0, minimum=1)
                max_frames = gr.Number(
                    config.default_max_frames,
                    label=f"max frames (at most {config.max_frames})",
                    precision=0,
                    minimum=1,
                    maximum=config.max_frames,
                    elem_id="pano3d-max-frames",
                )
                model = gr.Dropdown(choices, value=choices[0][1], label="model", elem_id="pano3d-model")
                with gr.Accordion("Settings", open=False, elem_id="pano3d-settings"):
                    keyframes = gr.Slider(1, 64, value=20, step=1, label="keyframes (online backbone memory)")
                    resolution = gr.Number(
                        0,
                        label="model input size in pixels (0 = the model's own)",
                        precision=0,
                        minimum=0,
                        elem_id="pano3d-resolution",
                    )
                precision = gr.Radio(
                    list(PRECISIONS), value=config.precision, label="precision", elem_id="pano3d-precision"
                )
                classes = gr.Dropdown(
                    [MODEL_CLASSES, *BUILTIN_NAMES],
                    value=MODEL_CLASSES,
                    label="class set",
                    elem_id="pano3d-classes",
                )
                custom = gr.Textbox(
                    label="or your own classes (comma-separated, open vocabulary)",
                    placeholder="chair, rice cooker, parquet",
                    elem_id="pano3d-custom-classes",
                )
                go = gr.Button("Reconstruct", variant="primary", elem_id="pano3d-run")
                status = gr.HTML(message("info", "Ready."), elem_id="pano3d-status")
                download = gr.HTML("", elem_id="pano3d-download")
            with gr.Column(scale=2, min_width=480):
                viewer = gr.HTML(viewer_frame(None), elem_id="pano3d-viewer")
                with gr.Row():
                    text = gr.Textbox(
                        label="find in the scene (open-vocabulary query)",
                        placeholder="a lamp",
                        scale=4,
                        elem_id="pano3d-query",
                    )
                    find = gr.Button("Find", scale=1, elem_id="pano3d-find")
                query_status = gr.HTML("", elem_id="pano3d-query-status")
                query_table = gr.Dataframe(
                    headers=QUERY_COLUMNS,
                    label="top segments",
                    interactive=False,
                    elem_id="pano3d-query-table",
                )
                with gr.Tabs():
                    with gr.Tab("Segments"):
                        segments = gr.Dataframe(
                            headers=SEGMENT_COLUMNS, interactive=False, elem_id="pano3d-segments"
                        )
                    with gr.Tab("Frames"):
                        overlays = gr.Gallery(
                            label="per-frame segmentation", columns=4, elem_id="pano3d-overlays"
                        )
                    with gr.Tab("Relevance"):
                        relevance = gr.Gallery(
                            label="per-frame relevance", columns=4, elem_id="pano3d-relevance"
                        )
        go.click(
            run,
            [files, model, precision, keyframes, resolution, every, max_frames, classes, custom],
            [status, viewer, segments, overlays, download, query_status, query_table, relevance],
            concurrency_id="run",
            concurrency_limit=1,
        )
        for trigger in (find.click, text.submit):
            trigger(
                query,
                [text],
                [query_status, viewer, query_table, relevance],
                concurrency_id="query",
                concurrency_limit=2,
            )
        demo.unload(close)
    demo.queue(default_concurrency_limit=1, max_size=config.queue_size)
    return demo


def _as_path(item) -> Path:
    return Path(item if isinstance(item, str) else getattr(item, "name", item))
