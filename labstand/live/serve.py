"""``--live-serve``: the live page and the report over HTTP, on the loopback interface only.

The page works as a plain file; the server is for a browser that will not reload ``file://`` pages.
It binds to 127.0.0.1 (there is no host option: nothing off this machine can connect), answers GET and
HEAD only, and serves only ``live/`` and ``report/`` of the archive, never the raw data, the journal or
anything outside the archive. It runs in a daemon thread of ``labstand run`` and stops with it.
"""

from __future__ import annotations

import http.server
import logging
import posixpath
import threading
import urllib.parse
from pathlib import Path

from labstand.errors import ConfigError
from labstand.live import LIVE_DIR, LIVE_FILE

log = logging.getLogger(__name__)

#: The only address the server binds to.
LOOPBACK = "127.0.0.1"
#: The archive's folders it serves.
SERVED_DIRS = (LIVE_DIR, "report")


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    archive_root: Path | None = None  # set once the run's archive exists


class _Handler(http.server.SimpleHTTPRequestHandler):
    def __init__(self, request, client_address, server: _Server):
        self.root = server.archive_root
        super().__init__(request, client_address, server, directory=str(self.root or "."))

    def _allowed(self) -> Path | None:
        root = self.root
        path = posixpath.normpath(urllib.parse.unquote(urllib.parse.urlsplit(self.path).path))
        parts = [p for p in path.split("/") if p]
        if not parts or parts[0] not in SERVED_DIRS or any(p in ("..", ".") or p.startswith(".") for p in parts):
            return None
        target = root.joinpath(*parts).resolve()
        if root not in target.parents or not target.is_file():
            return None
        return target

    def do_GET(self) -> None:  # noqa: N802 - the http.server method name
        self._answer(head=False)

    def do_HEAD(self) -> None:  # noqa: N802
        self._answer(head=True)

    def _answer(self, *, head: bool) -> None:
        if urllib.parse.urlsplit(self.path).path in ("", "/"):
            self.send_response(302)
            self.send_header("Location", f"/{LIVE_DIR}/{LIVE_FILE}")
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        if self.root is None:
            self.send_error(503, "the run has not created its archive yet; reload in a moment")
            return
        if self._allowed() is None:
            self.send_error(404, "only the live page and the report are served")
            return
        super().do_HEAD() if head else super().do_GET()

    def end_headers(self) -> None:
        self.send_header("Cache-Control", "no-store")  # a reload must fetch the newest page
        super().end_headers()

    def list_directory(self, path):  # no directory listings
        self.send_error(404, "no directory listing")
        return None

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's signature
        log.debug("live server: " + format, *args)


class LiveServer:
    """A running loopback server; :attr:`url` is the live page, :meth:`close` stops it."""

    def __init__(self, httpd: _Server) -> None:
        self._httpd = httpd
        self._thread = threading.Thread(target=httpd.serve_forever, name="labstand-live-serve", daemon=True)
        self._thread.start()

    def serve(self, archive_dir: str | Path) -> None:
        """Serve this archive's live page and report from now on."""
        self._httpd.archive_root = Path(archive_dir).resolve()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._httpd.server_address[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}/{LIVE_DIR}/{LIVE_FILE}"

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> "LiveServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_live(archive_dir: str | Path | None, port: int = 0) -> LiveServer:
    """Serve ``archive_dir``'s live page and report on http://127.0.0.1:PORT (0: any free port).

    ``archive_dir`` may be None and given later (:meth:`LiveServer.serve`): ``labstand run`` binds the
    port before the rig opens, so a port in use stops it before anything moves.

    Raises
    ------
    ConfigError
        If the port is out of range or cannot be bound (in use).
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError("the live server's port must be an integer 0..65535", key="--live-serve", value=port,
                          allowed="0 (any free port) .. 65535")
    try:
        httpd = _Server((LOOPBACK, port), _Handler)
    except OSError as exc:
        raise ConfigError(f"cannot serve the live page on {LOOPBACK}:{port}: {exc.strerror or exc}",
                          key="--live-serve", value=port, allowed="a free port, or 0 for any") from exc
    server = LiveServer(httpd)
    if archive_dir is not None:
        server.serve(archive_dir)
    log.info("live page served at %s", server.url)
    return server
