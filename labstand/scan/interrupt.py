"""Ctrl-C during a scan, honoured at safe points.

Python runs a signal handler between bytecodes; when that happens inside a weakref callback or a
``__del__`` the KeyboardInterrupt is printed as "Exception ignored" and lost, and the scan runs on.
An operator's Ctrl-C must never be lost, so during a scan the first SIGINT only records the request,
and :func:`checkpoint` (called before every burst and every point, where the drive is at 0 V)
raises KeyboardInterrupt there. A second Ctrl-C raises at once.

The flag is module state because SIGINT itself is process-wide; it is cleared on leaving
:func:`deferred_ctrl_c`, so nothing leaks from one run to the next.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

log = logging.getLogger(__name__)

_requested = threading.Event()


@contextmanager
def deferred_ctrl_c() -> Iterator[None]:
    """Within the block the first Ctrl-C is a stop request for :func:`checkpoint`; outside the
    main thread (where signals cannot be handled) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def request_stop(signum, frame):  # noqa: ARG001 - the signal module's handler signature
        if _requested.is_set():
            raise KeyboardInterrupt("Ctrl-C pressed twice")
        _requested.set()
        log.warning("Ctrl-C: stopping before the next burst (press Ctrl-C again to stop at once)")

    _requested.clear()
    previous = signal.signal(signal.SIGINT, request_stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _requested.clear()


def checkpoint() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed: call where stopping is safe."""
    if _requested.is_set():
        raise KeyboardInterrupt("Ctrl-C")


def stop_requested() -> bool:
    return _requested.is_set()
