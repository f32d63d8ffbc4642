"""Watching and steering a run: documents for subscribers, and a control handle (pause, stop, re-tension).

Bluesky's subscriber idea: the run emits plain data *documents* at fixed moments and any number of
callbacks receive them; the run never waits for them to draw and never fails because of them.

Documents (``dict``; every one has ``kind`` and ``time_utc``), in the order a run emits them::

    start                 the archive exists: plan, configurations, how many points this run measures
    block  (phase start)  a tension block begins (its tension set)
    attempt ...           after every attempt at a point: its FRF, gate verdict, tension readings
    point                 after a point is written to the archive: status, reason, its selected FRF
    block  (phase retensioned | end)
    end                   the run is over: status, cause, what was measured

Point numbers: ``point_index`` is the archive's 0-based index, ``point_number`` = index + 1 is what
people see. Arrays (``f_Hz``, ``H1``, ``coherence``) are read-only views of the data being archived:
a callback that tries to change them in place raises and is detached, the archive is untouched.

Callbacks run on the measurement thread, between attempts and between points (the drive at 0 V),
never during a burst. A callback that raises ``Exception`` is logged with its traceback, detached for
the rest of the run (a subscriber object with all its methods) and noted in the archive journal; the
scan goes on. ``KeyboardInterrupt`` from a
callback is a stop like Ctrl-C. Heavy drawing belongs in a worker (:class:`labstand.live.LivePage`).

:class:`RunControl` is what a script or notebook holds to steer: ``pause()``, ``resume()``,
``stop(reason)``, ``retension()``. They take effect at the next point boundary (a point's attempts
are one unit, so nothing measured is thrown away); a stopped run closes its archive as
``interrupted`` (resumable with ``--resume``) and returns with status ``'stopped'``.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from labstand.archive.records import Attempt, PointRecord, block_name, utc_now
from labstand.scan.interrupt import checkpoint

log = logging.getLogger(__name__)

Document = dict[str, Any]
Callback = Callable[[Document], Any]

#: The document kinds, and the subscriber method that receives each.
HOOKS: dict[str, str] = {"start": "on_start", "block": "on_block", "attempt": "on_attempt", "point": "on_point",
                         "end": "on_end"}

#: How often a paused run looks for Ctrl-C [s] (wall clock: a pause is real time even on the simulated rig).
_PAUSE_POLL_S = 0.05


def _frozen(array: np.ndarray) -> np.ndarray:
    view = np.asarray(array).view()
    view.flags.writeable = False
    return view


def _callback_name(callback: Any) -> str:
    return str(getattr(callback, "__qualname__", None) or type(callback).__qualname__)


class Subscribers:
    """The callbacks of one run, by document kind. A raising callback is logged and detached.

    Parameters
    ----------
    subscribers : iterable of objects with some of ``on_start``, ``on_block``, ``on_attempt``, ``on_point``,
        ``on_end`` (each takes one document; missing ones are not called)
    hooks : mapping of hook name (``'on_point'`` ...) to callable, optional
    """

    def __init__(self, subscribers: Iterable[Any] = (), hooks: Mapping[str, Callback | None] | None = None) -> None:
        self._callbacks: dict[str, list[Callback]] = {kind: [] for kind in HOOKS}
        for subscriber in subscribers:
            for kind, method in HOOKS.items():
                callback = getattr(subscriber, method, None)
                if callable(callback):
                    self._callbacks[kind].append(callback)
        for method, callback in (hooks or {}).items():
            kinds = [k for k, m in HOOKS.items() if m == method]
            if not kinds:
                raise ValueError(f"unknown hook {method!r}; hooks: {', '.join(HOOKS.values())}")
            if callback is not None:
                if not callable(callback):
                    raise TypeError(f"{method} must be callable, got {type(callback).__name__}")
                self._callbacks[kinds[0]].append(callback)
        #: (callback name, document kind, error text) of every callback detached so far
        self.detached: list[tuple[str, str, str]] = []
        self.journal: Callable[[str, str, str], None] | None = None

    def __bool__(self) -> bool:
        return any(self._callbacks.values())

    def emit(self, doc: Document) -> None:
        """Give ``doc`` to every callback of its kind, in order of subscription."""
        kind = doc["kind"]
        for callback in list(self._callbacks[kind]):
            try:
                callback(dict(doc))  # each its own dict: one callback's edit is not the next one's input
            except Exception as exc:  # noqa: BLE001 - a watcher's bug must never end the scan
                name = _callback_name(callback)
                text = f"{type(exc).__name__}: {exc}"
                # one line, as every labstand message; the traceback at debug level (-vv)
                log.error("callback %s raised %s on the %r document; detached for the rest of the run",
                          name, text, kind)
                log.debug("traceback of %s", name, exc_info=True)
                # a subscriber object goes whole: its other methods would see a state it never finished
                owner = getattr(callback, "__self__", None)
                for kind_callbacks in self._callbacks.values():
                    kind_callbacks[:] = [c for c in kind_callbacks if c != callback and
                                         (owner is None or getattr(c, "__self__", None) is not owner)]
                self.detached.append((name, kind, text))
                if self.journal is not None:
                    try:
                        self.journal(name, kind, text)
                    except Exception:  # noqa: BLE001 - the journal note is a courtesy, the log has it
                        log.exception("could not journal the detached callback %s", name)


class RunControl:
    """Steer a running scan from a callback, another thread or a notebook button (thread-safe).

    Requests take effect at the next point boundary, with the drive at 0 V.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._resume = threading.Event()
        self._resume.set()
        self._waiting = threading.Event()
        self._stop_reason: str | None = None
        self._retension = False

    # ------------------------------------------------------------------ the user's side
    def pause(self) -> None:
        """Hold the scan before its next point until :meth:`resume` (or :meth:`stop`)."""
        self._resume.clear()

    def resume(self) -> None:
        self._resume.set()

    def stop(self, reason: str = "stopped by a callback") -> None:
        """End the scan before its next point; the finished points stay archived, resumable."""
        with self._lock:
            self._stop_reason = str(reason) or "stopped"
        self._resume.set()

    def retension(self) -> None:
        """Set the block's tension again before the next point (a slipping grip, creep)."""
        with self._lock:
            self._retension = True

    @property
    def paused(self) -> bool:
        """A pause is requested (the run may still be finishing its point)."""
        return not self._resume.is_set()

    @property
    def holding(self) -> bool:
        """The run is waiting at a point boundary because of a pause."""
        return self._waiting.is_set()

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def wait_until_holding(self, timeout_s: float | None = None) -> bool:
        """Block until the run is held at a point boundary (True) or ``timeout_s`` passed (False)."""
        return self._waiting.wait(timeout_s)

    # ------------------------------------------------------------------ the runner's side
    def hold(self, journal: Callable[..., None], *, before_point: int) -> str | None:
        """At a point boundary: wait while paused (Ctrl-C still stops), journalling the pause.

        Returns the stop reason when a stop was requested, else None.
        """
        if not self._resume.is_set() and self._stop_reason is None:
            journal("note", what="paused", before_point_number=before_point + 1)
            t0 = time.monotonic()
            self._waiting.set()
            try:
                while not self._resume.wait(_PAUSE_POLL_S):
                    checkpoint()
            finally:
                self._waiting.clear()
            journal("note", what="resumed", paused_s=round(time.monotonic() - t0, 3))
        return self._stop_reason

    def take_retension(self) -> bool:
        with self._lock:
            wanted, self._retension = self._retension, False
        return wanted


class RunEmitter:
    """The one place a run builds and emits its documents.

    Parameters
    ----------
    subscribers : Subscribers
    progress : object with ``done``, ``total`` and ``eta_s()`` (:class:`labstand.scan.progress.Progress`)
    """

    def __init__(self, subscribers: Subscribers, progress: Any) -> None:
        self.subscribers = subscribers
        self.progress = progress

    def _emit(self, kind: str, **fields: Any) -> None:
        if self.subscribers:
            self.subscribers.emit({"kind": kind, "time_utc": utc_now().isoformat(), **fields})

    def _progress(self) -> dict[str, Any]:
        return {"points_done": self.progress.done, "points_total": self.progress.total,
                "eta_s": self.progress.eta_s()}

    def start(self, *, archive: Any, session_name: str, simulated: bool | str, resumed: bool, plan: Any,
              session_config: Mapping[str, Any], rig_config: Mapping[str, Any], seed: int | None,
              simulated_roles: Iterable[str] = ()) -> None:
        # simulated: True, False or "mixed" (then simulated_roles says which), as the archive records it
        self._emit("start", archive=str(archive), session_name=session_name, simulated=simulated,
                   simulated_roles=list(simulated_roles), resumed=bool(resumed), seed=seed, x_m=list(plan.x_m),
                   tensions_N=list(plan.tensions_N),
                   blocks=[block_name(t) for t in plan.tensions_N], band_Hz=list(plan.quality.band_Hz),
                   f_stop_Hz=float(plan.excitation.f_stop_Hz), max_attempts=plan.quality.max_retries + 1,
                   estimated_duration_s=float(plan.estimated_duration_s()),
                   session_config=copy.deepcopy(dict(session_config)),
                   rig_config=copy.deepcopy(dict(rig_config)), **self._progress())

    def block(self, phase: str, *, block: str, tension_N: float, **fields: Any) -> None:
        self._emit("block", phase=phase, block=block, tension_N=float(tension_N), **fields, **self._progress())

    def attempt(self, *, block: str, tension_nominal_N: float, point_index: int, x_m: float, attempt_index: int,
                attempt: Attempt, max_attempts: int) -> None:
        if not self.subscribers:
            return
        self._emit("attempt", block=block, tension_nominal_N=float(tension_nominal_N), point_index=point_index,
                   point_number=point_index + 1, x_m=float(x_m), attempt_number=attempt_index + 1,
                   max_attempts=max_attempts, passed=bool(attempt.passed), reason=attempt.reason,
                   min_coherence=float(attempt.min_coherence), tension_before_N=float(attempt.tension_before_N),
                   tension_after_N=float(attempt.tension_after_N),
                   vibrometer_range_m_s_per_V=float(attempt.vibrometer_range_m_s_per_V),
                   started_utc=attempt.started_utc.isoformat(), finished_utc=attempt.finished_utc.isoformat(),
                   quality=dict(attempt.quality), **_frf_fields(attempt), **self._progress())

    def point(self, record: PointRecord, path: Any) -> None:
        if not self.subscribers:
            return
        selected = record.attempts[record.selected_attempt]
        self._emit("point", block=record.block, tension_nominal_N=float(record.tension_nominal_N),
                   point_index=record.point_index, point_number=record.point_index + 1, x_m=float(record.x_m),
                   status=record.status, reason=record.reason, retries=record.retries,
                   attempts=len(record.attempts), selected_attempt_number=record.selected_attempt + 1,
                   min_coherence=float(record.min_coherence), tension_before_N=float(record.tension_before_N),
                   tension_after_N=float(record.tension_after_N), file=str(path), **_frf_fields(selected),
                   **self._progress())

    def end(self, *, status: str, archive: Any, measured: int, wall_s: float, cause: str = "", message: str = "",
            points: Iterable[Any] = ()) -> None:
        self._emit("end", status=status, archive=str(archive), measured=measured, wall_s=float(wall_s),
                   cause=cause, message=message, points=[p.as_json() for p in points], **self._progress())


def _frf_fields(attempt: Attempt) -> dict[str, Any]:
    frf = attempt.frf
    if frf is None:
        return {"f_Hz": None, "H1": None, "coherence": None, "reference": None}
    return {"f_Hz": _frozen(frf.f_Hz), "H1": _frozen(frf.H1), "coherence": _frozen(frf.coherence),
            "reference": frf.reference}
