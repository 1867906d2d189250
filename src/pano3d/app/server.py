"""The `pano3d app` web server: FastAPI + uvicorn, the gradio page mounted at /, two routes of ours.

    GET /pano3d/<token>/viewer.html          the session's viewer page (shown in an iframe)
    GET /pano3d/<token>/pano3d_result.zip    the session's whole output folder

Offline by construction: gradio's analytics are off (`offline_environment`, set by `pano3d app`
before this module is imported, and `Blocks(analytics_enabled=False)`), its cache lives in the
sessions' temporary root (removed at exit), there is no share link (the page is served by our own
uvicorn, never `Blocks.launch`), and the viewer page itself makes no network request (its CSP).
"""

from __future__ import annotations

import logging
import re
import signal
import socket
import sys
from collections.abc import Callable

import gradio as gr
import uvicorn
from fastapi import FastAPI, HTTPException
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse

from pano3d.app.config import AppConfig, MiB, offline_environment
from pano3d.app.results import result_zip
from pano3d.app.sessions import SessionStore
from pano3d.app.ui import CSS, build_blocks

logger = logging.getLogger("pano3d.app")
TOKEN = re.compile(r"^[A-Za-z0-9_-]{16,64}$")


def build_app(config: AppConfig, choices: list[tuple[str, str]], store: SessionStore):
    """The ASGI app: our routes first, then the gradio page at /."""
    offline_environment(store.root / "gradio")  # gradio reads its cache folder when the app is built
    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)

    def session_of(token: str):
        session = store.by_token(token) if TOKEN.match(token) else None
        if session is None or not session.has_result():
            raise HTTPException(status_code=404, detail="no such result (the session may have ended)")
        return session

    @app.get("/pano3d/{token}/viewer.html")
    def viewer(token: str):
        path = session_of(token).result_dir / "viewer.html"
        return FileResponse(
            path,
            media_type="text/html",
            headers={"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"},
        )

    @app.get("/pano3d/{token}/pano3d_result.zip")
    async def download(token: str):
        session = session_of(token)
        path = await run_in_threadpool(result_zip, session)
        return FileResponse(path, media_type="application/zip", filename="pano3d_result.zip")

    demo = build_blocks(config, choices, store)
    return gr.mount_gradio_app(
        app,
        demo,
        path="",
        server_name=config.host,
        server_port=config.port,
        footer_links=[],
        max_file_size=config.max_file_mb * MiB,
        allowed_paths=[str(store.root)],
        enable_monitoring=False,
        ssr_mode=False,
        pwa=False,
        mcp_server=False,
        css=CSS,
    )


def listen(host: str, port: int) -> socket.socket:
    """A listening socket on (host, port); port 0 picks a free one."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def serve(
    config: AppConfig,
    choices: list[tuple[str, str]],
    store: SessionStore | None = None,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Serve until interrupted; the sessions' temporary root is removed on the way out."""
    store = SessionStore(config.max_sessions, config.session_ttl_s) if store is None else store
    try:
        app = build_app(config, choices, store)
        sock = listen(config.host, config.port)
        host, port = sock.getsockname()[:2]
        url = f"http://{'[' + host + ']' if ':' in host else host}:{port}/"
        if on_ready is not None:
            on_ready(url)
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", timeout_graceful_shutdown=2))
        sys.stdout.flush()
        # uvicorn shuts down on SIGTERM, then raises it again with the handler found before it: make
        # that one an interrupt (as Ctrl-C) so the `finally` below still removes the temporary root
        signal.signal(signal.SIGTERM, _interrupt)
        server.run(sockets=[sock])
    finally:
        store.close_all()


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
