"""``LivePage``: the run subscriber that keeps ``ARCHIVE/live/index.html`` up to date from a worker process.

On the measurement's side it only puts each document on a queue (the queue's feeder thread pickles
it: microseconds for an FRF); the worker (:mod:`labstand.live.worker`) draws and writes. Nothing here
imports numpy or matplotlib.

    from labstand.live import LivePage
    from labstand.scan import load_session, run_session

    with LivePage() as live:                          # the worker starts now, while the rig opens
        result = run_session(load_session("sessions/dry_run.toml"), subscribers=[live])
    print(live.path)                                  # ARCHIVE/live/index.html, final version
"""

from __future__ import annotations

import itertools
import logging
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from labstand.errors import LabstandError
from labstand.live.worker import pump, write_frame

log = logging.getLogger(__name__)


class LiveViewError(LabstandError):
    """The live page's worker is gone or did not answer."""


class LivePage:
    """Subscriber that writes the live page of a run (see the module docstring).

    Parameters
    ----------
    reload_s : float
        How often the open page reloads itself [s].
    report_after : bool
        A session report will follow the scan: after the end the page says it is being built and keeps
        reloading until :meth:`close` links it.
    """

    def __init__(self, *, reload_s: float = 2.0, report_after: bool = False) -> None:
        if not (isinstance(reload_s, (int, float)) and reload_s > 0):
            raise ValueError(f"reload_s must be > 0 s, got {reload_s!r}")
        self._tokens = itertools.count(1)
        self._closed = False
        self.path: Path | None = None
        self.errors: list[str] = []
        level = logging.getLogger("labstand").getEffectiveLevel()
        self._process = subprocess.Popen(
            [sys.executable, "-m", "labstand.live", f"{float(reload_s):g}", "1" if report_after else "0",
             str(level)], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        # the measurement thread only enqueues; this thread pickles and writes, and may block on a full pipe
        self._outgoing: queue.SimpleQueue = queue.SimpleQueue()
        self._replies: queue.Queue = queue.Queue()
        self._feeder = threading.Thread(target=self._feed, name="labstand-live-feeder", daemon=True)
        self._feeder.start()
        threading.Thread(target=pump, args=(self._process.stdout, self._replies), name="labstand-live-replies",
                         daemon=True).start()

    def _feed(self) -> None:
        stdin = self._process.stdin
        while True:
            message = self._outgoing.get()
            if message is None:
                break
            try:
                write_frame(stdin, message)
            except (BrokenPipeError, OSError, ValueError):
                break  # the worker is gone; _send reports it
        try:
            stdin.close()
        except OSError:
            pass

    def _alive(self) -> bool:
        return self._process.poll() is None and self._feeder.is_alive()

    # ------------------------------------------------------------------ subscriber
    def on_start(self, doc: dict[str, Any]) -> None:
        from labstand.live.page import live_page_path

        self.path = live_page_path(doc["archive"])
        self._send(("doc", doc))

    def on_block(self, doc: dict[str, Any]) -> None:
        self._send(("doc", doc))

    def on_attempt(self, doc: dict[str, Any]) -> None:
        self._send(("doc", doc))

    def on_point(self, doc: dict[str, Any]) -> None:
        self._send(("doc", doc))

    def on_end(self, doc: dict[str, Any]) -> None:
        self._send(("doc", doc))

    def _gone(self) -> LiveViewError:
        return LiveViewError(f"the live page's worker stopped (exit code {self._process.poll()}); "
                             f"its messages are on stderr")

    def _send(self, message: tuple[str, Any]) -> None:
        if self._closed:
            raise LiveViewError("the live page was closed")
        if not self._alive():
            raise self._gone()  # raising detaches this subscriber from the run; the scan goes on
        self._outgoing.put(message)

    # ------------------------------------------------------------------ the caller's side
    def _wait(self, kind: str, token: Any, timeout_s: float) -> tuple:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                message = self._replies.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise LiveViewError(f"the live page's worker did not answer within {timeout_s:g} s") from None
                continue
            if message is None:
                raise self._gone()
            for error in message[-1]:
                log.warning("live page: %s", error)
            self.errors.extend(message[-1])
            if message[0] == kind and (token is None or message[1] == token):
                return message

    def sync(self, timeout_s: float = 60.0) -> Path | None:
        """Wait until the page shows every document sent so far; returns its path."""
        token = next(self._tokens)
        self._send(("sync", token))
        self._wait("synced", token, timeout_s)
        return self.path

    def close(self, *, report: str | Path | None = None, timeout_s: float = 60.0) -> Path | None:
        """Write the final page (linking ``report`` when given) and stop the worker. Idempotent."""
        if self._closed:
            return self.path
        try:
            if self._alive():
                self._outgoing.put(("close", {"report": None if report is None else str(report)}))
                self._wait("closed", None, timeout_s)
        finally:
            self._closed = True
            self._outgoing.put(None)
            try:
                self._process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout=5.0)
        return self.path

    def __enter__(self) -> "LivePage":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
