"""Per-browser-tab sessions of `pano3d app`: a private temporary folder and the current result.

    store = SessionStore(max_sessions=8, ttl_s=3600)
    session = store.get(session_hash)     # created on first use, folder ROOT/<token>/
    store.close(session_hash)             # the tab closed: its folder is removed
    store.close_all()                     # the server stops: ROOT is removed

A session's folder holds inputs/ (the uploads of the last run), result/ (the `pano3d.save` output
of the last run) and download.zip. Its `token` (random, unguessable) names it in the URLs of the
viewer page and the zip; the session hash of the web framework never leaves the server.
"""

from __future__ import annotations

import secrets
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Session:
    """One browser tab. queries: the texts queried on the current result, in order (the viewer has
    one relevance mode per text); version: bumped whenever result/ changes (cache-busting the viewer
    URL); busy: held while a run or a query works on the folder."""

    token: str
    folder: Path
    queries: list[str] = field(default_factory=list)
    version: int = 0
    last_used: float = field(default_factory=time.monotonic)
    busy: threading.Lock = field(default_factory=threading.Lock)

    @property
    def inputs_dir(self) -> Path:
        return self.folder / "inputs"

    @property
    def result_dir(self) -> Path:
        return self.folder / "result"

    @property
    def zip_path(self) -> Path:
        return self.folder / "download.zip"

    def has_result(self) -> bool:
        return (self.result_dir / "viewer.html").is_file()


class SessionStore:
    """Thread-safe map session key -> `Session`, with idle expiry and a cap on open sessions."""

    def __init__(self, max_sessions: int = 8, ttl_s: float = 3600.0, root: Path | None = None) -> None:
        self.max_sessions = max_sessions
        self.ttl_s = ttl_s
        self.root = Path(root) if root else Path(tempfile.mkdtemp(prefix="pano3d-app-"))
        self.root.mkdir(parents=True, exist_ok=True)
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    def get(self, key: str) -> Session:
        """The session of `key`, created (with an empty folder) on first use."""
        with self._lock:
            self._expire_locked()
            session = self._sessions.get(key)
            if session is None:
                token = secrets.token_urlsafe(16)
                folder = self.root / token
                folder.mkdir()
                session = self._sessions[key] = Session(token, folder)
                idle = sorted(
                    (k for k, s in self._sessions.items() if k != key and not s.busy.locked()),
                    key=lambda k: self._sessions[k].last_used,
                )
                for oldest in idle[: max(0, len(self._sessions) - self.max_sessions)]:
                    self._remove_locked(oldest)  # a running session is never evicted
            session.last_used = time.monotonic()
            return session

    def by_token(self, token: str) -> Session | None:
        with self._lock:
            for session in self._sessions.values():
                if secrets.compare_digest(session.token, token):
                    session.last_used = time.monotonic()
                    return session
            return None

    def close(self, key: str) -> None:
        with self._lock:
            self._remove_locked(key)

    def close_all(self) -> None:
        with self._lock:
            for key in list(self._sessions):
                self._remove_locked(key)
        shutil.rmtree(self.root, ignore_errors=True)

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def _expire_locked(self) -> None:
        now = time.monotonic()
        for key in [k for k, s in self._sessions.items() if now - s.last_used > self.ttl_s]:
            if not self._sessions[key].busy.locked():
                self._remove_locked(key)

    def _remove_locked(self, key: str) -> None:
        session = self._sessions.pop(key, None)
        if session is not None:
            shutil.rmtree(session.folder, ignore_errors=True)
