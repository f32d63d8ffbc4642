"""The live page's worker process: receives the run's documents, draws, rewrites ``live/index.html``.

It runs in a process of its own (``python -m labstand.live``, at lower priority), so drawing
never shares the measurement's interpreter, its GIL or its core. A plain subprocess rather than
multiprocessing: a spawned multiprocessing child re-imports the caller's main script, which breaks
every script without an ``if __name__ == "__main__"`` guard. Messages are length-prefixed pickles on
the worker's stdin and stdout (:func:`write_frame`, :func:`read_frame`); stray prints go to stderr. It always draws the newest state: documents that
arrive while a page is being drawn are all applied before the next page, so a fast simulated run
gets fewer pages, never a backlog, and the page after the last document is the complete one.

Between blocks of a tension sweep it updates the FE model to the finished block (``labstand.fit``),
and the next blocks' last-attempt figure is drawn against that model.

This module imports only the standard library at the top: the BLAS thread limit and the priority are
set before numpy loads.
"""

from __future__ import annotations

import logging
import os
import pickle
import queue
import signal
import struct
import sys
import threading
import time
import traceback
from typing import Any, BinaryIO

log = logging.getLogger(__name__)


_LENGTH = struct.Struct("<Q")


def write_frame(stream: BinaryIO, message: Any) -> None:
    """One message: its pickle's length (8 bytes, little-endian), then the pickle."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(data)) + data)
    stream.flush()


def read_frame(stream: BinaryIO) -> Any:
    """The next message; raises EOFError when the other side closed the pipe."""
    header = stream.read(_LENGTH.size)
    if len(header) < _LENGTH.size:
        raise EOFError("pipe closed")
    (size,) = _LENGTH.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError("pipe closed inside a message")
    return pickle.loads(data)


def pump(stream: BinaryIO, into: "queue.Queue[Any]") -> None:
    """Read frames from ``stream`` into a queue until EOF, then put None."""
    try:
        while True:
            into.put(read_frame(stream))
    except (EOFError, OSError):
        pass
    finally:
        into.put(None)


def _lower_priority() -> None:
    from labstand.blas import one_thread_by_default

    one_thread_by_default()
    nice = getattr(os, "nice", None)
    if nice is not None:
        try:
            nice(5)
        except OSError:
            pass


def _batch(inbox: "queue.Queue[Any]", timeout_s: float | None) -> list[tuple[str, Any]]:
    """Every message waiting: blocks up to ``timeout_s`` for the first (None: for ever; [] on timeout).
    The run's process gone reads as a close."""
    try:
        messages = [inbox.get(timeout=timeout_s)]
    except queue.Empty:
        return []
    while True:
        try:
            messages.append(inbox.get_nowait())
        except queue.Empty:
            break
    if None in messages:  # the run's process closed the pipe (or died): finish with what we have
        messages = [m for m in messages if m is not None] + [("close", {"report": None, "orphaned": True})]
    return messages


def _fit_for_next_blocks(state: Any, block: str) -> Any:
    from labstand.live.state import FittedModel
    from labstand.report import optional

    fit, why = optional.fit_block(state.archive, block)
    if fit is None:
        log.warning("live view: %s; the next blocks are compared with the nominal model", why)
        return state.fitted
    sign = -1.0 if fit.result.polarity_flipped else 1.0
    return FittedModel(block=block, design=fit.result.design, input_scale=float(fit.input_scale), sign=sign)


def worker_main(inbox: "queue.Queue[Any]", send: Any, reload_s: float, report_after: bool) -> None:
    """The worker's loop.

    A page is written at most every ``reload_s / 2`` (a browser reloading every ``reload_s`` sees every
    state it could), at once for a sync or the close: on the rig, where attempts are tens of seconds
    apart, that is a page per attempt; a fast simulated run gets a page per second, not a backlog.

    Messages in: ``("doc", document)``, ``("sync", token)``, ``("close", {"report": path or None})``.
    Messages out (through ``send``): ``("synced", token, errors)``, ``("closed", path or None, errors)``.
    """
    from labstand.live.page import LiveFigures, live_page_path, render_page, write_page
    from labstand.live.state import LiveState

    state, figures = LiveState(), LiveFigures()
    errors: list[str] = []
    fit_after: list[str] = []
    min_interval_s = 0.5 * reload_s
    last_page, pending = -float("inf"), False
    while True:
        wait_s = max(0.0, min_interval_s - (time.monotonic() - last_page)) if pending else None
        messages = _batch(inbox, wait_s)
        changed, close, syncs = False, None, []
        for tag, payload in messages:
            if tag == "doc":
                try:
                    state.apply(payload)
                    changed = True
                except Exception as exc:  # noqa: BLE001 - a bad document must not end the view
                    errors.append(f"could not apply a {payload.get('kind')!r} document: {type(exc).__name__}: {exc}")
                    log.debug("%s", traceback.format_exc())
                if payload.get("kind") == "block" and payload.get("phase") == "end" and \
                        state.blocks and payload["block"] != state.blocks[-1]:
                    fit_after.append(payload["block"])
            elif tag == "sync":
                syncs.append(payload)
            elif tag == "close":
                close = payload
                if close.get("orphaned") and state.end is None and state.archive is not None:
                    state.apply({"kind": "end", "status": "unfinished", "time_utc": state.updated_utc,
                                 "message": "the run's process stopped without ending the scan (killed?)",
                                 "measured": state.points_done, "wall_s": float("nan")})
        page = None
        pending = pending or changed
        due = pending and time.monotonic() - last_page >= min_interval_s
        if state.archive is not None and (due or syncs or close is not None):
            pending, last_page = False, time.monotonic()
            report = None if close is None else close.get("report")
            t0 = time.perf_counter()
            try:
                page = write_page(live_page_path(state.archive), render_page(
                    state, figures, final=close is not None, report=report,
                    report_pending=report_after and close is None, reload_s=reload_s))
            except Exception as exc:  # noqa: BLE001 - the next document gets another try
                errors.append(f"could not write the live page: {type(exc).__name__}: {exc}")
                log.debug("%s", traceback.format_exc())
            log.debug("page after %d message(s) in %.0f ms", len(messages), 1e3 * (time.perf_counter() - t0))
        for token in syncs:
            send(("synced", token, errors[:]))
            errors.clear()
        if close is not None:
            if not close.get("orphaned"):
                send(("closed", None if page is None else str(page), errors[:]))
            return
        while fit_after:
            block = fit_after.pop(0)
            try:
                state.fitted = _fit_for_next_blocks(state, block)
            except Exception as exc:  # noqa: BLE001 - the nominal model stays
                errors.append(f"model updating of {block} failed: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    """``python -m labstand.live RELOAD_S REPORT_AFTER LOG_LEVEL`` (started by LivePage)."""
    args = sys.argv[1:] if argv is None else argv
    reload_s, report_after, log_level = float(args[0]), args[1] == "1", int(args[2])
    _lower_priority()
    # Ctrl-C reaches the whole process group: the run handles it and then closes this worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=log_level, format="labstand live: %(message)s", stream=sys.stderr)
    # numpy before the reader thread starts: unpickling arrays there while this thread imports numpy
    # would meet a half-initialised module
    import labstand.live.page  # noqa: F401

    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print must not corrupt the replies
    inbox: "queue.Queue[Any]" = queue.Queue()
    threading.Thread(target=pump, args=(sys.stdin.buffer, inbox), daemon=True).start()
    try:
        worker_main(inbox, lambda message: write_frame(replies, message), reload_s, report_after)
    except BrokenPipeError:
        pass  # the run's process went away
    sys.stderr.flush()
    # the reader thread may still block on stdin: finalising the interpreter under it aborts, and every
    # page is already written atomically, so leave at once
    os._exit(0)
