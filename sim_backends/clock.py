"""The virtual clock: simulated time advances with what the instruments do; nothing sleeps."""

from __future__ import annotations

import logging
from collections.abc import Callable

log = logging.getLogger(__name__)


class VirtualClock:
    """Simulated time in seconds.

    Instruments call :meth:`advance` with the time their action takes (a burst, a move, a serial
    round trip). :meth:`sleep` is the same thing under the name an orchestrator expects, so a session can
    be handed ``clock.sleep`` and ``clock.now_s`` in place of ``time.sleep`` and ``time.monotonic``.

    Parameters
    ----------
    start_s : float
        Time at creation, s.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)
        self._listeners: list[Callable[[float], None]] = []

    def now_s(self) -> float:
        """Current virtual time, s."""
        return self._t

    def advance(self, dt_s: float) -> float:
        """Move time forward by ``dt_s`` >= 0 seconds; returns the new time."""
        if not dt_s >= 0.0:
            raise ValueError(f"virtual time can only move forward, got dt_s={dt_s!r}")
        self._t += float(dt_s)
        for listener in self._listeners:
            listener(self._t)
        return self._t

    def sleep(self, dt_s: float) -> None:
        """Wait ``dt_s`` seconds of virtual time (returns at once in wall time)."""
        self.advance(dt_s)

    def on_advance(self, listener: Callable[[float], None]) -> None:
        """Call ``listener(t_s)`` after every advance (time-triggered faults)."""
        self._listeners.append(listener)
