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
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labstand.archive import ArchivePlan, SessionArchive, block_name, utc_now
from labstand.archive.frames import gate_metric
from labstand.archive.session import is_half_created
from labstand.errors import ConfigError, InstrumentError
from labstand.rig import Rig, validate_snapshot
from labstand.scan.capabilities import (Reseedable, SettleClock, WallClock, find_capability, find_clock,
                                        simulated_roles, simulation_of)
from labstand.scan.closed_loop import check_control, control_lines, control_todo, run_control_blocks
from labstand.scan.hooks import Callback, RunControl, RunEmitter, Subscribers
from labstand.scan.interrupt import StopRequested, checkpoint, deferred_ctrl_c, hold_stop_signals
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
    simulated : bool or str
        True (simulated rig), False (real instruments) or ``"mixed"``.
    status : str
        ``'complete'``, ``'incomplete'``, or ``'stopped'`` (by :meth:`RunControl.stop`; the archive is
        closed as interrupted and can be resumed).
    points : tuple of PointSummary
        Every finished point of the archive (from earlier runs too), block by block.
    measured : int
        Points (closed-loop tests) measured by this run.
    wall_s : float
        Wall time of this run, s.
    control : dict or None
        A closed-loop session's summary (:func:`labstand.scan.closed_loop.session_summary`): stability,
        peak voltage, predicted against measured damping per mode, the verdict; None for a scan.
    simulated_roles : tuple of str
        The roles that were simulated.
    """

    archive: Path
    simulated: bool | str
    status: str
    points: tuple[PointSummary, ...]
    measured: int
    wall_s: float
    control: dict[str, Any] | None = None
    simulated_roles: tuple[str, ...] = ()

    def as_json(self) -> dict[str, Any]:
        out = {"archive": str(self.archive), "simulated": self.simulated,
               "simulated_roles": list(self.simulated_roles), "status": self.status,
               "measured": self.measured, "wall_s": self.wall_s, "points": [p.as_json() for p in self.points],
               "control": self.control}
        return out

    def summary(self) -> str:
        counts = {s: sum(p.status == s for p in self.points) for s in ("ok", "retried", "failed")}
        if self.simulated is True:
            kind = "simulated rig"
        elif self.simulated is False:
            kind = "real rig"
        else:
            kind = "mixed rig: simulated " + ", ".join(self.simulated_roles)
        where = f"archive {self.archive} ({kind}): {self.status}, "
        if self.control is not None:
            lines = [f"{where}closed loop, {self.measured} test(s) measured in {self.wall_s:.1f} s"]
            lines.extend(control_lines(self.control))
            return "\n".join(lines)
        lines = [f"{where}"
                 f"{len(self.points)} points ({counts['ok']} ok, {counts['retried']} retried, "
                 f"{counts['failed']} failed); {self.measured} measured in {self.wall_s:.1f} s"]
        for p in self.points:
            if p.status == "failed":
                lines.append(f"  failed: {p.block} point {p.point} (x = {p.x_m * 1e3:.1f} mm): {p.reason}")
        return "\n".join(lines)


def default_archive_dir(session: Session) -> Path:
    """``<output_dir>/<name>_<UTC time>`` for a new archive (the name in ASCII, at most 100 characters, so
    the folder name fits every file system)."""
    stamp = utc_now().strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if (c.isascii() and c.isalnum()) or c in "-_." else "_" for c in session.name)[:100]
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


def stopped_result(directory: str | Path) -> RunResult:
    """What a run that stopped early (Ctrl-C, a fault) left in its archive, as a RunResult: every finished
    point, the archive's status, and the points the stopped run measured (from its journal)."""
    archive = SessionArchive.open(directory)
    stops = [e for e in archive.events() if e["kind"] == "interruption"]
    measured = int(stops[-1].get("measured", 0)) if stops else 0
    return RunResult(archive=Path(directory), simulated=archive.metadata.simulated, status=archive.status,
                     points=archive_points(archive), measured=measured, wall_s=float("nan"))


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
                on_point: Callback | None = None, on_end: Callback | None = None,
                allowed_visa_libraries: Sequence[str] = ()) -> RunResult:
    """Run (or resume) a session end to end.

    Parameters
    ----------
    session : Session, optional
        What to do; optional with ``resume`` (then rebuilt from the archive). With both, the session's plan
        must equal the archived one. A folder left half-created by a run killed before it wrote
        ``session.json`` needs the session: it is started again in that folder.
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
    allowed_visa_libraries : sequence of str
        VISA libraries the operator allowed on the command line (see :func:`labstand.rig.load_rig`).

    Returns
    -------
    RunResult

    Raises
    ------
    ConfigError, SafetyLimitError
        Before anything moves (bad session, plan outside the rig's limits, an archived rig configuration
        that would not pass as a new rig file).
    InstrumentError, KeyboardInterrupt, TensionNotSetError
        After the drive was put at 0 V and the interruption journalled; the archive can be resumed. Ctrl-C,
        SIGTERM and SIGHUP all arrive as :class:`~labstand.scan.interrupt.StopRequested` (a KeyboardInterrupt).
        The exception carries ``archive_dir`` and ``resume_command``.
    """
    t0 = time.monotonic()
    subs = Subscribers(subscribers, {"on_start": on_start, "on_block": on_block, "on_attempt": on_attempt,
                                     "on_point": on_point, "on_end": on_end})
    control = control if control is not None else RunControl()
    allowed = tuple(allowed_visa_libraries)
    restart_in_place = False
    if resume is not None and session is not None and is_half_created(resume):
        restart_in_place = True   # killed before session.json: nothing was measured, start it there
    elif resume is not None:
        stored = SessionArchive.open(resume)   # a half-created folder without SESSION: says the one command
        # the archived rig configuration gets no more trust than a new rig file
        validate_snapshot(stored.metadata.rig_config, file=str(Path(resume) / "session.json"), backends=backends,
                          allowed_visa_libraries=allowed)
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

    resuming = resume is not None and not restart_in_place

    # the stop handlers first: a SIGTERM while the rig opens is a request the first checkpoint honours
    with deferred_ctrl_c(), Rig.open(session.rig_path, backends=backends, allowed_visa_libraries=allowed) as rig:
        check = plan.check(rig)  # before anything moves or is energized
        control_check = check_control(rig, session) if session.control is not None else None
        sim_roles = simulated_roles(rig)
        simulated = simulation_of(rig.roles, sim_roles)
        clock = clock or find_clock(rig) or WallClock()
        # a simulated rig has no operator to ask: without a tension actuator it measures at the world's tension
        setter = TensionSetter(rig, clock, tolerance_N=plan.quality.tension_tolerance_N,
                               assume=assume_tension or simulated is True, prompt=prompt, interactive=interactive,
                               simulated=simulated is True)
        setter.ensure_possible()
        seedable = find_capability(rig, Reseedable)
        run_seed = _resume_seed(session.seed, n_resumes) if resuming else session.seed
        if seedable is not None and run_seed is not None:
            seedable.reseed(run_seed)
        identities = _identities(rig)
        if resume is not None:
            directory = Path(resume)
        else:
            directory = Path(out) if out is not None else default_archive_dir(session)
        resume_command = f"labstand run --resume {directory}"
        try:
            if resuming:
                archive = SessionArchive.resume(directory, run_seed=run_seed, identities=identities,
                                                rig_config_changed=rig.config.snapshot() != stored.metadata.rig_config)
            else:
                archive = SessionArchive.create(
                    directory, session_config=session.config, rig_config=rig.config.snapshot(), seed=session.seed,
                    simulated=simulated, simulated_roles=sim_roles, identities=identities,
                    plan=ArchivePlan(x_m=plan.x_m, tensions_N=plan.tensions_N, details=plan.as_dict()))
        except BaseException as exc:
            if not resuming and is_half_created(directory):  # stopped while creating: only SESSION restarts it
                _name_the_way_back(exc, directory, f"labstand run {session.path or 'SESSION'} --resume {directory}")
            raise
        measured = 0
        stopped: str | None = None
        control_summary = None
        meter = Progress(0, enabled=progress, stream=progress_stream)
        emit = RunEmitter(subs, meter)
        try:
            if resuming and previous_status == "unfinished":
                archive.record_event("interruption", cause="killed",
                                     message="the previous run stopped without closing the archive "
                                             "(killed or power lost); found on resume")
            if session.control is not None:
                todo = control_todo(archive, session)
            else:
                todo = {b: [i for i in range(plan.n_points) if i not in archive.completed_points(b)]
                        for b in archive.blocks()}
            meter = Progress(sum(len(v) for v in todo.values()), enabled=progress, stream=progress_stream)
            emit = RunEmitter(subs, meter)
            meter.message(f"resuming {directory}: {meter.total} point(s) left" if resuming else plan.describe())
            log.info("drive budget: %.3g V peak in, %.3g V at the bimorph", check.budget.peak_input_V,
                     check.budget.peak_output_V)
            subs.journal = lambda name, kind, error: archive.record_event(
                "note", what="callback detached", callback=name, document=kind, error=error)
            emit.start(archive=directory, session_name=session.name, simulated=simulated, resumed=resuming,
                       plan=plan, session_config=session.config, rig_config=rig.config.snapshot(),
                       seed=session.seed, simulated_roles=sim_roles)
            if plan.home_stage:
                rig.scan_stage.home()
            if control_check is not None:
                control_summary = run_control_blocks(rig, session, archive, setter, clock, meter, control_check)
                measured = meter.done
            else:
                for tension in plan.tensions_N:
                    block = block_name(tension)
                    if not todo[block]:
                        continue
                    # before the tension changes
                    stopped = control.hold(archive.record_event, before_point=todo[block][0])
                    if stopped is not None:
                        break
                    established = setter.set(tension, plan.tension_settle_s)
                    archive.record_event("block_start", block=block, tension_N=tension,
                                         tension_reading_N=established.reading_N, method=established.method,
                                         first_point=todo[block][0], resumed=len(todo[block]) < plan.n_points)
                    emit.block("start", block=block, tension_N=tension, tension_reading_N=established.reading_N,
                               method=established.method, points_todo=[i + 1 for i in todo[block]])
                    command = plan.drive_waveform()
                    # the block's point tensions so far (a resumed block starts from the archived ones)
                    block_tensions = [0.5 * (float(a["tension_before_N"]) + float(a["tension_after_N"]))
                                      for a in archive.point_summaries(block)] \
                        if len(todo[block]) < plan.n_points else []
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
                            block_tensions = []  # a new tension: the block's running median starts again
                        label = f"{block} point {index + 1} (x = {plan.x_m[index] * 1e3:.1f} mm)"
                        meter.start_point(label)
                        record = measure_point(
                            rig, plan, block=block, tension_nominal_N=tension, point_index=index, clock=clock,
                            command_V=command, on_attempt=lambda k, attempt: emit.attempt(
                                block=block, tension_nominal_N=tension, point_index=index, x_m=plan.x_m[index],
                                attempt_index=k, attempt=attempt, max_attempts=plan.quality.max_retries + 1),
                            block_tensions_N=block_tensions)
                        selected = record.selected
                        block_tensions.append(0.5 * (selected.tension_before_N + selected.tension_after_N))
                        path = archive.write_point(record)
                        measured += 1
                        meter.point_done(label, record.status, record.retries)
                        emit.point(record, path)
                    if stopped is not None:
                        break
                    emit.block("end", block=block, tension_N=tension)
        except BaseException as exc:
            # From here on no stop signal may cut the handling short: the drive to 0 V first, then the
            # journal; Rig.__exit__ repeats the safe state and closes.
            hold_stop_signals()
            _name_the_way_back(exc, directory, resume_command)
            rig.safe_state()
            cause = interruption_cause(exc)
            where = {k: getattr(exc, k) for k in ("role", "port") if getattr(exc, k, None) is not None}
            try:
                archive.record_event("interruption", cause=cause, error=type(exc).__name__, message=str(exc),
                                     measured=meter.done, **where)
            finally:
                archive.close("interrupted")
            meter.message(f"interrupted ({cause}: {exc}); finished points are kept in {directory}; "
                          f"continue with: {resume_command}")
            emit.end(status="interrupted", archive=directory, measured=meter.done, wall_s=time.monotonic() - t0,
                     cause=cause, message=str(exc))
            raise
        complete = False
        try:
            if stopped is not None:
                rig.safe_state()
                archive.record_event("interruption", cause="stopped", message=stopped, measured=measured)
                meter.message(f"stopped ({stopped}); finished points are kept in {directory}; "
                              f"continue with: {resume_command}")
            points = archive_points(archive)
            if control_check is not None:
                done = sum(len(archive.completed_tests(b)) for b in archive.blocks())
                complete = done == len(session.control.tests()) * len(plan.tensions_N)
            else:
                complete = len(points) == plan.n_points * len(plan.tensions_N)
        finally:
            # every point is on disk: a failure to summarise must not leave the session looking killed
            archive.close("interrupted" if stopped is not None else
                          None if control_check is None else "complete" if complete else "incomplete")
        status = "stopped" if stopped is not None else "complete" if complete else "incomplete"
        emit.end(status=status, archive=directory, measured=measured, wall_s=time.monotonic() - t0,
                 cause="stopped" if stopped is not None else "", message=stopped or "", points=points)
    return RunResult(archive=directory, simulated=simulated, status=status, points=points, measured=measured,
                     wall_s=time.monotonic() - t0, control=control_summary, simulated_roles=sim_roles)


def interruption_cause(exc: BaseException) -> str:
    """How the journal names what stopped a run: ``ctrl-c``, ``sigterm``, ``sighup``, ``fault`` (an
    instrument or its link) or ``error``."""
    if isinstance(exc, StopRequested):
        return exc.cause
    if isinstance(exc, KeyboardInterrupt):
        return "ctrl-c"
    return "fault" if isinstance(exc, InstrumentError) else "error"


def _name_the_way_back(exc: BaseException, directory: Path, command: str) -> None:
    """Attach where the finished points are and the command that continues, for the command line's hint."""
    exc.archive_dir = directory  # type: ignore[attr-defined]
    exc.resume_command = command  # type: ignore[attr-defined]
