"""A plain-text progress line on stderr: point i/n, block, retries, ETA. No dependency."""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _hms(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """Progress of a session. On a terminal one line is redrawn; otherwise one line per point.

    Parameters
    ----------
    total : int
        Points still to measure in this run (all blocks).
    stream : text stream, optional
        Default ``sys.stderr``.
    enabled : bool
        False prints nothing.
    """

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool = True, width: int = 20) -> None:
        self.total = max(int(total), 0)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self.done = 0
        self.retries = 0
        self.failed = 0
        self._t0 = time.monotonic()
        try:
            self._tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self._tty = False

    def eta_s(self) -> float | None:
        """Seconds left, from the mean time per point so far (None before the first point)."""
        if self.done == 0:
            return None
        return (time.monotonic() - self._t0) / self.done * (self.total - self.done)

    def line(self, label: str) -> str:
        filled = self.width * self.done // self.total if self.total else self.width
        eta = self.eta_s()
        return (f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} done: {label} "
                f"retries {self.retries} failed {self.failed} ETA {'?' if eta is None else _hms(eta)}")

    def _write(self, text: str) -> None:
        # the terminal may be gone (SIGHUP: the window was closed): progress must never stop a scan
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):
            self.enabled = False

    def _emit(self, text: str, final: bool = False) -> None:
        if not self.enabled:
            return
        if self._tty:
            self._write("\r" + text + "\x1b[K" + ("\n" if final else ""))
        else:
            self._write(text + "\n")

    def start_point(self, label: str) -> None:
        if self._tty:
            self._emit(self.line(f"{label} measuring"))

    def point_done(self, label: str, status: str, retries: int) -> None:
        self.done += 1
        self.retries += retries
        self.failed += status == "failed"
        self._emit(self.line(f"{label} {status}"), final=self.done == self.total)

    def message(self, text: str) -> None:
        if self.enabled:
            self._write(("\r\x1b[K" if self._tty else "") + text + "\n")
