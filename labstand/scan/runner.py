"""Running a session: open the rig, check the plan, measure every point of every block, archive it.

:func:`run_session` is the whole of ``labstand run``. Order of events::

    open rig -> plan.check(rig) (nothing moved yet) -> identify instruments -> create/resume archive
    -> home stage -> per block: set tension -> per unfinished point: measure_point -> write_point
    -> archive closed ('complete') -> rig safe (drive at 0 V) and closed

Every exit path puts the drive at 0 V: the rig is made safe first (``Rig.safe_state``) the moment
anything goes wrong, then the interruption is journalled, then the rig's ``with`` block closes it.
A killed process leaves the finished points; :func:`run_session` with ``resume=DIR`` journals the
interruption it finds and continues with the first unfinished point.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labstand.archive import ArchivePlan, SessionArchive, block_name, utc_now
from labstand.archive.frames import gate_metric
from labstand.errors import ConfigError, InstrumentError
from labstand.rig import Rig
from labstand.scan.capabilities import Reseedable, SettleClock, WallClock, find_capability, find_clock, rig_is_simulated
from labstand.scan.hooks import Callback, RunControl, RunEmitter, Subscribers
from labstand.scan.interrupt import checkpoint, deferred_ctrl_c
from labstand.scan.measure import measure_point
from labstand.scan.progress import Progress
from labstand.scan.session import Session, session_from_archive_config
from labstand.scan.tension import Prompt, TensionSetter

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PointSummary:
    """One finished point, as ``labstand run --json`` reports it."""

    block: str
    tension_nominal_N: float
    point_index: int
    x_m: float
    status: str
    reason: str
    retries: int
    min_coherence: float
    tension_N: float
    gate_coherence: float = float("nan")

    @property
    def point(self) -> int:
        """The point's number for people (1-based)."""
        return self.point_index + 1

    def as_json(self) -> dict[str, Any]:
        def finite(v: float) -> float | None:
            return v if np.isfinite(v) else None

        return {"block": self.block, "point": self.point, "point_index": self.point_index, "x_m": self.x_m,
                "x_mm": 1e3 * self.x_m, "status": self.status, "reason": self.reason, "retries": self.retries,
                "gate_coherence": finite(self.gate_coherence), "min_coherence": finite(self.min_coherence),
                "tension_N": self.tension_N, "tension_nominal_N": self.tension_nominal_N}


@dataclass(frozen=True)
class RunResult:
    """What a run did.

    Attributes
    ----------
    archive : Path
        The session archive directory.
    simulated : bool
    status : str
        ``'complete'``, ``'incomplete'``, or ``'stopped'`` (by :meth:`RunControl.stop`; the archive is
        closed as interrupted and can be resumed).
    points : tuple of PointSummary
        Every finished point of the archive (from earlier runs too), block by block.
    measured : int
        Points measured by this run.
    wall_s : float
        Wall time of this run, s.
    """

    archive: Path
    simulated: bool
    status: str
    points: tuple[PointSummary, ...]
    measured: int
    wall_s: float

    def as_json(self) -> dict[str, Any]:
        return {"archive": str(self.archive), "simulated": self.simulated, "status": self.status,
                "measured": self.measured, "wall_s": self.wall_s, "points": [p.as_json() for p in self.points]}

    def summary(self) -> str:
        counts = {s: sum(p.status == s for p in self.points) for s in ("ok", "retried", "failed")}
        lines = [f"archive {self.archive} ({'simulated' if self.simulated else 'real'} rig): {self.status}, "
                 f"{len(self.points)} points ({counts['ok']} ok, {counts['retried']} retried, "
                 f"{counts['failed']} failed); {self.measured} measured in {self.wall_s:.1f} s"]
        for p in self.points:
            if p.status == "failed":
                lines.append(f"  failed: {p.block} point {p.point} (x = {p.x_m * 1e3:.1f} mm): {p.reason}")
        return "\n".join(lines)


def default_archive_dir(session: Session) -> Path:
    """``<output_dir>/<name>_<UTC time>`` for a new archive."""
    stamp = utc_now().strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in session.name)
    return session.output_dir / f"{safe}_{stamp}"


def archive_points(archive: SessionArchive) -> tuple[PointSummary, ...]:
    """Summaries of every finished point of an archive (attributes only, no data read)."""
    out = []
    for block in archive.blocks():
        tension = archive.plan.tension_of(block)
        for attrs in archive.point_summaries(block):
            before, after = float(attrs["tension_before_N"]), float(attrs["tension_after_N"])
            out.append(PointSummary(block=block, tension_nominal_N=tension, point_index=int(attrs["point_index"]),
                                    x_m=float(attrs["x_m"]), status=str(attrs["status"]),
                                    reason=str(attrs.get("reason", "")), retries=int(attrs["retries"]),
                                    min_coherence=float(attrs["min_coherence"]), tension_N=0.5 * (before + after),
                                    gate_coherence=gate_metric(attrs)))
    return tuple(out)


def _identities(rig: Rig) -> dict[str, str]:
    return {role: str(rig.get(role).identify()) for role in rig.roles}


def _resume_seed(seed: int | None, n_resumes: int) -> int | None:
    # a resumed run must not replay the noise of the first run's first points
    if seed is None:
        return None
    return int(np.random.SeedSequence([seed, n_resumes]).generate_state(1)[0])


def run_session(session: Session | None = None, *, out: str | Path | None = None, resume: str | Path | None = None,
                backends: Mapping[str, Callable[..., Any]] | None = None, assume_tension: bool = False,
                prompt: Prompt | None = None, interactive: bool | None = None, clock: SettleClock | None = None,
                progress: bool = True, progress_stream: Any = None, subscribers: Iterable[Any] = (),
                control: RunControl | None = None, on_start: Callback | None = None,
                on_block: Callback | None = None, on_attempt: Callback | None = None,
                on_point: Callback | None = None, on_end: Callback | None = None) -> RunResult:
    """Run (or resume) a session end to end.

    Parameters
    ----------
    session : Session, optional
        What to do; optional with ``resume`` (then rebuilt from the archive). With both, the session's plan
        must equal the archived one.
    out : path, optional
        Archive directory for a new session (default :func:`default_archive_dir`).
    resume : path, optional
        Existing archive to continue at its first unfinished point.
    backends : mapping, optional
        Extra backend factories by name (tests, lab scripts), see :func:`labstand.rig.load_rig`.
    assume_tension : bool
        Never prompt: measure at the tension on the strip (checked against the band).
    prompt, interactive
        Operator prompt (default :func:`input`) and whether it can be used (default: stdin is a terminal).
    clock : SettleClock, optional
        Default: the rig's own (simulated) clock if it has one, else the wall clock.
    progress : bool
        Show the progress line on ``progress_stream`` (default stderr).
    subscribers : iterable, optional
        Objects with any of ``on_start``, ``on_block``, ``on_attempt``, ``on_point``, ``on_end``
        (e.g. :class:`labstand.live.LivePage`, :func:`labstand.live.notebook_view`).
    control : RunControl, optional
        Pause, stop or re-tension the run from a callback or another thread.
    on_start, on_block, on_attempt, on_point, on_end : callable, optional
        Single callbacks, each given one document (see :mod:`labstand.scan.hooks`). A raising callback
        is logged and detached; the scan goes on.

    Returns
    -------
    RunResult

    Raises
    ------
    ConfigError, SafetyLimitError
        Before anything moves (bad session, plan outside the rig's limits).
    InstrumentError, KeyboardInterrupt, TensionNotSetError
        After the drive was put at 0 V and the interruption journalled; the archive can be resumed.
    """
    t0 = time.monotonic()
    subs = Subscribers(subscribers, {"on_start": on_start, "on_block": on_block, "on_attempt": on_attempt,
                                     "on_point": on_point, "on_end": on_end})
    control = control if control is not None else RunControl()
    if resume is not None:
        stored = SessionArchive.open(resume)
        archived = session_from_archive_config(stored.metadata.session_config, archive_dir=resume)
        if session is not None and session.plan.as_dict() != archived.plan.as_dict():
            raise ConfigError("the session file's plan differs from the archived one; resume without SESSION or "
                              "with the same session", file=str(session.path), key="plan",
                              allowed=f"the plan stored in {Path(resume) / 'session.json'}")
        session = archived
        previous_status = stored.status
        n_resumes = sum(e["kind"] == "resume" for e in stored.events()) + 1
    elif session is None:
        raise ConfigError("run_session needs a session or resume=DIR", key="session")
    plan = session.plan

    with Rig.open(session.rig_path, backends=backends) as rig, deferred_ctrl_c():
        check = plan.check(rig)  # before anything moves or is energized
        simulated = rig_is_simulated(rig)
        clock = clock or find_clock(rig) or WallClock()
        # a simulated rig has no operator to ask: without a tension actuator it measures at the world's tension
        setter = TensionSetter(rig, clock, tolerance_N=plan.quality.tension_tolerance_N,
                               assume=assume_tension or simulated, prompt=prompt, interactive=interactive,
                               simulated=simulated)
        setter.ensure_possible()
        seedable = find_capability(rig, Reseedable)
        run_seed = session.seed if resume is None else _resume_seed(session.seed, n_resumes)
        if seedable is not None and run_seed is not None:
            seedable.reseed(run_seed)
        identities = _identities(rig)
        if resume is None:
            directory = Path(out) if out is not None else default_archive_dir(session)
            archive = SessionArchive.create(
                directory, session_config=session.config, rig_config=rig.config.snapshot(), seed=session.seed,
                simulated=simulated, identities=identities,
                plan=ArchivePlan(x_m=plan.x_m, tensions_N=plan.tensions_N, details=plan.as_dict()))
        else:
            directory = Path(resume)
            archive = SessionArchive.resume(directory, run_seed=run_seed, identities=identities,
                                            rig_config_changed=rig.config.snapshot() != stored.metadata.rig_config)
            if previous_status == "unfinished":
                archive.record_event("interruption", cause="killed",
                                     message="the previous run stopped without closing the archive "
                                             "(killed or power lost); found on resume")
        todo = {b: [i for i in range(plan.n_points) if i not in archive.completed_points(b)]
                for b in archive.blocks()}
        meter = Progress(sum(len(v) for v in todo.values()), enabled=progress, stream=progress_stream)
        meter.message(plan.describe() if resume is None else
                      f"resuming {directory}: {meter.total} point(s) left")
        log.info("drive budget: %.3g V peak in, %.3g V at the bimorph", check.budget.peak_input_V,
                 check.budget.peak_output_V)
        measured = 0
        stopped: str | None = None
        emit = RunEmitter(subs, meter)
        subs.journal = lambda name, kind, error: archive.record_event(
            "note", what="callback detached", callback=name, document=kind, error=error)
        emit.start(archive=directory, session_name=session.name, simulated=simulated, resumed=resume is not None,
                   plan=plan, session_config=session.config, rig_config=rig.config.snapshot(), seed=session.seed)

        try:
            if plan.home_stage:
                rig.scan_stage.home()
            for tension in plan.tensions_N:
                block = block_name(tension)
                if not todo[block]:
                    continue
                stopped = control.hold(archive.record_event, before_point=todo[block][0])  # before the tension changes
                if stopped is not None:
                    break
                established = setter.set(tension, plan.tension_settle_s)
                archive.record_event("block_start", block=block, tension_N=tension,
                                     tension_reading_N=established.reading_N, method=established.method,
                                     first_point=todo[block][0], resumed=len(todo[block]) < plan.n_points)
                emit.block("start", block=block, tension_N=tension, tension_reading_N=established.reading_N,
                           method=established.method, points_todo=[i + 1 for i in todo[block]])
                command = plan.drive_waveform()
                for index in todo[block]:
                    checkpoint()
                    stopped = control.hold(archive.record_event, before_point=index)
                    if stopped is not None:
                        break
                    if control.take_retension():
                        established = setter.set(tension, plan.tension_settle_s)
                        archive.record_event("note", what="retensioned", block=block, tension_N=tension,
                                             tension_reading_N=established.reading_N, method=established.method)
                        emit.block("retensioned", block=block, tension_N=tension,
                                   tension_reading_N=established.reading_N, method=established.method)
                    label = f"{block} point {index + 1} (x = {plan.x_m[index] * 1e3:.1f} mm)"
                    meter.start_point(label)
                    record = measure_point(
                        rig, plan, block=block, tension_nominal_N=tension, point_index=index, clock=clock,
                        command_V=command, on_attempt=lambda k, attempt: emit.attempt(
                            block=block, tension_nominal_N=tension, point_index=index, x_m=plan.x_m[index],
                            attempt_index=k, attempt=attempt, max_attempts=plan.quality.max_retries + 1))
                    path = archive.write_point(record)
                    measured += 1
                    meter.point_done(label, record.status, record.retries)
                    emit.point(record, path)
                if stopped is not None:
                    break
                emit.block("end", block=block, tension_N=tension)
        except BaseException as exc:
            # drive to 0 V first, then tell the journal; Rig.__exit__ repeats the safe state and closes
            rig.safe_state()
            cause = ("ctrl-c" if isinstance(exc, KeyboardInterrupt)
                     else "fault" if isinstance(exc, InstrumentError) else "error")
            try:
                archive.record_event("interruption", cause=cause, error=type(exc).__name__, message=str(exc),
                                     measured=measured)
            finally:
                archive.close("interrupted")
            meter.message(f"interrupted ({cause}: {exc}); finished points are kept in {directory}; "
                          f"continue with: labstand run --resume {directory}")
            exc.archive_dir = directory  # type: ignore[attr-defined]  # lets the CLI name it in its hint
            emit.end(status="interrupted", archive=directory, measured=measured, wall_s=time.monotonic() - t0,
                     cause=cause, message=str(exc))
            raise
        try:
            if stopped is not None:
                rig.safe_state()
                archive.record_event("interruption", cause="stopped", message=stopped, measured=measured)
                meter.message(f"stopped ({stopped}); finished points are kept in {directory}; "
                              f"continue with: labstand run --resume {directory}")
            points = archive_points(archive)
        finally:
            # every point is on disk: a failure to summarise must not leave the session looking killed
            archive.close("interrupted" if stopped is not None else None)
        status = ("stopped" if stopped is not None
                  else "complete" if len(points) == plan.n_points * len(plan.tensions_N) else "incomplete")
        emit.end(status=status, archive=directory, measured=measured, wall_s=time.monotonic() - t0,
                 cause="stopped" if stopped is not None else "", message=stopped or "", points=points)
    return RunResult(archive=directory, simulated=simulated, status=status, points=points, measured=measured,
                     wall_s=time.monotonic() - t0)
