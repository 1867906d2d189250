"""`pano3d app [--model M] [--host 127.0.0.1] [--port 7860]`: the interactive web app."""

from __future__ import annotations

import argparse
import importlib.util
import sys

from pano3d.errors import UserError

# start-up time: gradio, torch and the model are imported only when the verb runs

HELP = "interactive web app: upload photos or a video, view and query the 3D result (needs pano3d[app])"
DEFAULT_MODEL = "pano3d-synth-small"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        action="append",
        help=f"model folder or shipped name to offer; repeat for several, the first is the default "
        f"(default {DEFAULT_MODEL})",
    )
    parser.add_argument("--models-dir", help="also offer every model folder inside this folder")
    parser.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=7860, help="port (default 7860; 0 = any free port)")
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    parser.add_argument(
        "--precision", choices=("auto", "fp32", "bf16", "int8"), default="auto", help="default precision"
    )
    parser.add_argument("--max-files", type=int, default=64, help="files per upload (default 64)")
    parser.add_argument("--max-file-mb", type=int, default=200, help="MB per file (default 200)")
    parser.add_argument("--max-total-mb", type=int, default=500, help="MB per upload in all (default 500)")
    parser.add_argument("--max-frames", type=int, default=200, help="frames per run (default 200)")
    parser.add_argument("--max-sessions", type=int, default=8, help="browser tabs kept at once (default 8)")


def run(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("gradio") is None:
        raise UserError("the app needs the 'app' extra: pip install 'pano3d[app]'")
    from pano3d.app.config import AppConfig, offline_environment
    from pano3d.app.models import model_choices
    from pano3d.cli.predict import check_device

    config = AppConfig(
        host=args.host,
        port=args.port,
        models=args.model or [DEFAULT_MODEL],
        device=args.device,
        precision=args.precision,
        max_files=args.max_files,
        max_file_mb=args.max_file_mb,
        max_total_mb=args.max_total_mb,
        max_frames=args.max_frames,
        max_sessions=args.max_sessions,
    )
    config.validate()
    check_device(config.device)
    choices = model_choices(config.models, args.models_dir)
    if not config.is_local:
        sys.stderr.write(
            f"pano3d app: warning: listening on {config.host}: anyone who can reach this machine can use "
            "the app and its uploads\n"
        )

    from pano3d.app.sessions import SessionStore

    def ready(url: str) -> None:
        sys.stdout.write(f"pano3d app: serving on {url} (Ctrl-C stops it)\n")
        sys.stdout.flush()

    store = SessionStore(config.max_sessions, config.session_ttl_s)
    try:
        offline_environment(store.root / "gradio")  # before gradio is imported: its cache in our root
        from pano3d.app.server import serve

        serve(config, choices, store, on_ready=ready)
    except OSError as exc:
        raise UserError(f"cannot listen on {config.host}:{config.port}: {exc.strerror or exc}") from None
    finally:
        store.close_all()
    return 0
