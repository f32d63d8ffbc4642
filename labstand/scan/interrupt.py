"""Stop requests (Ctrl-C, SIGTERM, SIGHUP) during a scan, honoured at safe points.

Python runs a signal handler between bytecodes; when that happens inside a weakref callback or a
``__del__`` the KeyboardInterrupt is printed as "Exception ignored" and lost, and the scan runs on.
An operator's Ctrl-C must never be lost, so during a scan the first stop signal only records the
request, and :func:`checkpoint` (called before every burst and every point, where the drive is at 0 V)
raises :class:`StopRequested` there. A second signal raises at once.

SIGTERM (``kill``, a service manager, a shutdown) and SIGHUP (the terminal closed) are treated exactly
like Ctrl-C: the drive goes to 0 V first, the interruption is journalled, the resume command is printed.
Once a stop has been raised, further signals are only logged until the block is left: the drive must
reach 0 V and the journal must be written however fast the operator presses Ctrl-C again.

The flags are module state because signals are process-wide; they are cleared on leaving
:func:`deferred_ctrl_c`, so nothing leaks from one run to the next.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

log = logging.getLogger(__name__)

#: The signals that stop a scan like Ctrl-C (SIGHUP only where the platform has it).
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))

_requested = threading.Event()
_stopping = threading.Event()   # a stop was raised: the interruption is being handled
_signal_name: list[str] = []


class StopRequested(KeyboardInterrupt):
    """A stop signal (Ctrl-C, SIGTERM, SIGHUP) ended the scan. A KeyboardInterrupt, so every path that
    handles Ctrl-C (the rig's safe state, the archive, the command line's exit code 130) handles it.

    Attributes
    ----------
    signal_name : str
        ``"SIGINT"``, ``"SIGTERM"`` or ``"SIGHUP"``.
    """

    def __init__(self, signal_name: str, message: str) -> None:
        super().__init__(message)
        self.signal_name = signal_name

    @property
    def cause(self) -> str:
        """How the journal names it: ``ctrl-c``, ``sigterm``, ``sighup``."""
        return "ctrl-c" if self.signal_name == "SIGINT" else self.signal_name.lower()


def _label(name: str) -> str:
    return "Ctrl-C" if name == "SIGINT" else name


def _raise_stop(name: str, message: str) -> None:
    _stopping.set()
    raise StopRequested(name, message)


@contextmanager
def deferred_ctrl_c() -> Iterator[None]:
    """Within the block the first stop signal is a request for :func:`checkpoint`; outside the main
    thread (where signals cannot be handled) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def request_stop(signum, frame):  # noqa: ARG001 - the signal module's handler signature
        name = signal.Signals(signum).name
        if _stopping.is_set():
            log.warning("%s: already stopping; the drive is being made safe and the journal written", _label(name))
            return
        if _requested.is_set():
            _raise_stop(name, f"{_label(name)} after a stop request: stopping at once")
        _requested.set()
        _signal_name[:] = [name]
        log.warning("%s: stopping before the next burst (press Ctrl-C again to stop at once)", _label(name))

    _requested.clear()
    _stopping.clear()
    previous = {sig: signal.signal(sig, request_stop) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _requested.clear()
        _stopping.clear()
        _signal_name.clear()


def checkpoint() -> None:
    """Raise :class:`StopRequested` if a stop signal came: call where stopping is safe."""
    if _requested.is_set():
        name = _signal_name[0] if _signal_name else "SIGINT"
        _raise_stop(name, _label(name))


def stop_requested() -> bool:
    return _requested.is_set()


def hold_stop_signals() -> None:
    """From now until the block is left, stop signals are only logged (the interruption is being handled)."""
    _stopping.set()


def ignore_stop_signals() -> None:
    """The process is ending because of a stop: later signals must not cut the final message short."""
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
