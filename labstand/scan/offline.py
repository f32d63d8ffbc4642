"""Everything about a session that can be checked without hardware (``labstand run SESSION --plan``).

The rig file is loaded and validated by the rig loader (schema, backends installed), and the plan is
held against the same checks the run makes once the rig is open (:meth:`ScanPlan.check_travel`,
:meth:`ScanPlan.check_source_limit`, the amplifier's voltage and current budget), fed from what can
be known offline:

- a role whose backend builds it without opening anything (``labstand.rig.builds_offline``: the
  configuration-only Trek amplifier, every simulated instrument) is built and asked, exactly as the run
  will ask it;
- any other role is read from its validated rig-file keys (``x_min_m``/``x_max_m``, ``max_amplitude_V``,
  ``monitor_range_V``, ``max_points``, the load cell's ``capacity_N``), when it has them;
- what neither can tell is listed as "not checked" (the run checks it once the rig is open).

A closed-loop session (``[control]``) gets the checks the run makes before its first loop
(:func:`labstand.scan.closed_loop.check_control`): a DAQ that closes a loop, the watchdog's command limit
from the voltage budget, the loop rate against the anti-alias filter, a fixed vibrometer range, the
initial condition, and every ring-down burst and closed-loop chirp through the budget.

Beyond the run's own checks it estimates the record sizes against the machine: the bursts of one point
(or the loop records of one test) in memory and the archive on disk. Nothing is opened, moved or energized.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from labstand.errors import ConfigError, LabstandError, SafetyLimitError
from labstand.rig.loader import ROLES, RigConfig, load_rig
from labstand.rig.registry import ENTRY_POINT_GROUP, BackendContext, builds_offline
from labstand.rig.rig import build_instrument
from labstand.scan.session import Session

log = logging.getLogger(__name__)

OK, FAILED, NOT_CHECKED = "ok", "failed", "not checked"

#: Channels one burst keeps in memory and on disk (drive command, drive monitor, velocity), float64.
_CHANNELS_PER_BURST = 3
#: Bytes per FRF line on disk: H1, H2 (complex128), coherence, f (float64).
_FRF_BYTES_PER_LINE = 16 + 16 + 8 + 8
#: A point's bursts may use at most this fraction of the machine's physical memory.
_MEMORY_FRACTION = 0.5


@dataclass(frozen=True)
class OfflineCheck:
    """One check: ``status`` is ``"ok"``, ``"failed"`` or ``"not checked"``; ``detail`` says what was
    compared, or why it failed, or why it could not be checked; ``safety`` marks limits of the rig;
    ``error`` is a failure's exception (its file and key)."""

    name: str
    status: str
    detail: str
    safety: bool = False
    error: LabstandError | None = field(default=None, compare=False, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "detail": self.detail}


@dataclass(frozen=True)
class OfflineReport:
    """All checks of one session, in order, and the rig time the session takes if every point (or every
    loop test) passes first time [s]."""

    session: Session
    rig: RigConfig
    checks: tuple[OfflineCheck, ...]
    estimated_duration_s: float = 0.0

    @property
    def ok(self) -> bool:
        return all(c.status != FAILED for c in self.checks)

    @property
    def failures(self) -> tuple[OfflineCheck, ...]:
        return tuple(c for c in self.checks if c.status == FAILED)

    def describe(self) -> str:
        lines = ["checked without hardware (nothing opened, moved or energized):"]
        width = max(len(c.name) for c in self.checks)
        for c in self.checks:
            mark = {OK: "ok", FAILED: "FAILED", NOT_CHECKED: "-"}[c.status]
            lines.append(f"  {c.name:<{width}}  {mark:<6}  {c.detail}")
        return "\n".join(lines)

    def error(self) -> LabstandError:
        """The first failure as the error ``labstand run --plan`` exits with (one line)."""
        first = self.failures[0]
        more = len(self.failures) - 1
        also = f" (and {more} more)" if more else ""
        if first.safety:
            return SafetyLimitError(f"plan check failed: {first.name}: {first.detail}{also}")
        exc = first.error
        session_file = str(self.session.path) if self.session.path else None
        if isinstance(exc, ConfigError):   # its file and key stay where an error document puts them
            return ConfigError(f"plan check failed: {first.name}: {exc.reason}{also}", file=exc.file or session_file,
                               key=exc.key, value=exc.value, allowed=exc.allowed)
        return ConfigError(f"plan check failed: {first.name}: {first.detail}{also}", file=session_file)


def _distribution_of(backend: str) -> str:
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == backend:
            dist = getattr(ep, "dist", None)
            return f"{dist.name} {dist.version}" if dist is not None else ep.value
    return "given in Python"


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} TB"  # pragma: no cover


def _physical_memory_bytes() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # not POSIX (Windows): not checked
        return None


def _existing_ancestor(path: Path) -> Path:
    path = path.resolve()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


class _Checker:
    """Runs the checks in order, turning each typed failure into a failed check."""

    def __init__(self) -> None:
        self.checks: list[OfflineCheck] = []

    def run(self, name: str, check: Callable[[], str | None], *, safety: bool = False,
            unchecked: str = "") -> None:
        try:
            detail = check()
        except SafetyLimitError as exc:
            self.checks.append(OfflineCheck(name, FAILED, str(exc), safety=True, error=exc))
            return
        except LabstandError as exc:
            self.checks.append(OfflineCheck(name, FAILED, str(exc), safety=safety, error=exc))
            return
        if detail is None:
            self.checks.append(OfflineCheck(name, NOT_CHECKED, unchecked, safety=safety))
        else:
            self.checks.append(OfflineCheck(name, OK, detail, safety=safety))


@dataclass(frozen=True)
class _Sizes:
    """What a session keeps: the worst of one unit (a point's attempts, a test's loop runs) in memory,
    the archive expected and at worst, and the rig time if everything passes first time."""

    unit: str
    unit_worst_bytes: float
    what: str
    key: str
    remedy: str
    expected_bytes: float
    worst_bytes: float
    duration_s: float


def _scan_sizes(session: Session) -> _Sizes:
    plan = session.plan
    acq, q = plan.acquisition, plan.quality
    attempt_bytes = (_CHANNELS_PER_BURST * acq.averages * acq.n_samples * 8
                     + (acq.n_samples // 2 + 1) * _FRF_BYTES_PER_LINE)
    point_worst_bytes = attempt_bytes * (q.max_retries + 1)
    n_points = plan.n_points * len(plan.tensions_N)
    return _Sizes(unit="point", unit_worst_bytes=point_worst_bytes,
                  what=f"{q.max_retries + 1} attempts x {acq.averages} bursts x {acq.n_samples} samples",
                  key="acquisition.record_s", remedy="fewer averages, a shorter record, a lower fs_Hz or fewer retries",
                  expected_bytes=n_points * attempt_bytes, worst_bytes=n_points * point_worst_bytes,
                  duration_s=plan.estimated_duration_s())


def _control_sizes(session: Session) -> _Sizes:
    from labstand.scan.closed_loop import LOOP_RUN_BYTES_PER_SAMPLE, MAX_RANGE_RETRIES, block_programs

    plan, control = session.plan, session.control
    assert control is not None
    expected = largest = 0.0
    duration = 0.0
    for tension in plan.tensions_N:
        duration += plan.tension_settle_s + plan.acquisition.settle_s
        for _, program, runs in block_programs(session, tension):
            test_bytes = program.n_samples * runs * LOOP_RUN_BYTES_PER_SAMPLE
            expected += test_bytes
            largest = max(largest, test_bytes)
            duration += runs * program.n_samples / control.fs_Hz + control.ring_down.settle_s
    attempts = MAX_RANGE_RETRIES + 1   # an over-ranged test is repeated one range coarser, its runs kept
    return _Sizes(unit="test", unit_worst_bytes=largest * attempts,
                  what=f"up to {attempts} attempts of its loop records", key="control.frf.record_s",
                  remedy="shorter ring-down or closed-loop FRF records, fewer averages or a lower control.fs_Hz",
                  expected_bytes=expected, worst_bytes=expected * attempts, duration_s=duration)


class _OfflineRig:
    """The instruments built offline, where :func:`labstand.scan.capabilities.find_capability` looks."""

    def __init__(self, built: Mapping[str, Any], context: BackendContext) -> None:
        self.roles = tuple(built)
        self._built = built
        self.context = context

    def get(self, role: str) -> Any:
        return self._built[role]


def _control_checks(checker: "_Checker", session: Session, config: RigConfig, offline: Callable[[str], Any],
                    setting: Callable[[str, str], Any], built: Mapping[str, Any], context: BackendContext) -> _Sizes:
    """The closed-loop checks of :func:`labstand.scan.closed_loop.check_control`, fed from what is known
    offline; returns the session's record sizes."""
    from labstand.scan import closed_loop
    from labstand.scan.capabilities import InitialCondition, find_capability
    from labstand.scan.measure import conditioning_low_pass

    control = session.control
    assert control is not None
    file = str(session.path or "<session>")

    def daq() -> str | None:
        instrument = offline("daq")
        if instrument is None:
            return None
        closed_loop.check_loop_daq(instrument, file)
        return f"{config.roles['daq'].backend} DAQ runs hardware-timed single-point loops"

    daq_backend = config.roles["daq"].backend if "daq" in config.roles else "none"
    checker.run("closed-loop DAQ", daq,
                unchecked=f"DAQ backend {daq_backend!r} is not configuration-only; checked when the rig is opened")
    amplifier = offline("amplifier")
    limits: list[Any] = []

    def command_limit() -> str | None:
        if amplifier is None:
            return None
        limits.append(closed_loop.loop_limits(control, getattr(amplifier, "budget", None), file))
        return (f"{limits[0].describe()} ({limits[0].max_command_V * amplifier.gain:.4g} V at the bimorph"
                + (", the voltage budget's own)" if control.max_command_V is None else ")"))

    checker.run("loop command limit", command_limit, safety=True,
                unchecked="the amplifier is not configuration-only; the limit is derived from its budget when the "
                          "rig is opened")
    low_pass = conditioning_low_pass(config, "velocity")

    def loop_rate() -> str:
        gain = amplifier.gain if amplifier is not None else setting("amplifier", "gain")
        # the gain does not enter this check (the filter's cutoff against the loop's Nyquist frequency)
        closed_loop.check_loop_rate(control, float(gain) if gain else 1.0, low_pass, file)
        if low_pass is None:
            return f"loop at {control.fs_Hz:g} Hz; the rig file declares no anti-alias filter ([conditioning])"
        return (f"loop at {control.fs_Hz:g} Hz: Nyquist {control.fs_Hz / 2:g} Hz above the {low_pass.cutoff_Hz:g} Hz "
                "anti-alias cutoff")

    checker.run("loop rate", loop_rate)
    if control.vibrometer_range_mm_s_per_V is not None:
        def vibrometer_range() -> str | None:
            vibrometer = offline("vibrometer")
            if vibrometer is None:
                return None
            closed_loop.check_vibrometer_range(control, vibrometer.available_ranges(), file)
            return f"{control.vibrometer_range_mm_s_per_V:g} mm/s/V is one of the vibrometer's ranges"

        checker.run("loop vibrometer range", vibrometer_range,
                    unchecked="the vibrometer reports its ranges when it is opened")
    if control.ring_down.initial_condition:
        def initial_condition() -> str | None:
            for role in config.roles:
                offline(role)
            initial = find_capability(_OfflineRig(built, context), InitialCondition)
            if initial is None and len(built) < len(config.roles):
                return None    # a role not built here might still offer it
            closed_loop.check_initial_condition(control, initial, file)
            return f"the strip's initial state can be set ({type(initial).__name__})"

        checker.run("initial condition", initial_condition,
                    unchecked="some roles are built only when the rig is opened")

    def loop_excitations() -> str | None:
        if amplifier is None or not limits:
            return None
        peak = closed_loop.check_excitations(session, limits[0], amplifier.check_waveform, file)
        return (f"ring-down bursts and closed-loop chirps up to {peak:.3g} V at the amplifier input "
                f"({peak * amplifier.gain:.4g} V at the bimorph) within the loop limit and the voltage budget")

    checker.run("loop excitations", loop_excitations, safety=True,
                unchecked="needs the loop's command limit and a configuration-only amplifier")
    return _control_sizes(session)


def check_offline(session: Session, *, backends: Mapping[str, Callable[..., Any]] | None = None,
                  output_dir: str | os.PathLike[str] | None = None,
                  allowed_visa_libraries: Collection[str] = ()) -> OfflineReport:
    """Check ``session`` against its rig file and this machine without opening any instrument.

    Parameters
    ----------
    session : Session
    backends : mapping, optional
        Extra backend factories by name (as for :func:`labstand.rig.load_rig`).
    output_dir : path, optional
        Where the archive will go (default the session's ``output_dir``), for the disk-space check.
    allowed_visa_libraries : collection of str
        VISA libraries the rig file may name besides the standard ones (``--allow-visa-library``).

    Returns
    -------
    OfflineReport
        Every check with its status; ``report.ok`` is False if any failed.

    Raises
    ------
    ConfigError
        The rig file itself is invalid (schema, unknown or broken backend): nothing else can be checked.
    """
    config = load_rig(session.rig_path, backends=backends, allowed_visa_libraries=allowed_visa_libraries)
    plan = session.plan
    context = BackendContext(rig_path=config.path, rig=config)
    built: dict[str, Any] = {}
    checker = _Checker()

    def offline(role: str) -> Any:
        """The role's instrument if its backend builds it without hardware, else None."""
        rc = config.roles.get(role)
        if rc is None or not builds_offline(rc.factory, role):
            return None
        if role not in built:
            built[role] = build_instrument(config, role, context)
        return built[role]

    def setting(role: str, key: str) -> Any:
        rc = config.roles.get(role)
        return None if rc is None else rc.settings.get(key)

    def backends_installed() -> str:
        missing = [r for r in ROLES if r not in config.roles]
        if missing:
            raise ConfigError("a scan needs every role; the rig file has no " + ", ".join(f"[{r}]" for r in missing),
                              file=str(config.path), key=missing[0], allowed=", ".join(ROLES))
        return "; ".join(f"{role} {rc.backend} ({_distribution_of(rc.backend)})" for role, rc in config.roles.items())

    checker.run("rig file and backends", backends_installed)
    drive = plan.drive_waveform()
    fs = plan.acquisition.fs_Hz

    def source_limit() -> str | None:
        source = offline("chirp_source")
        limit = source.max_amplitude_V if source is not None else setting("chirp_source", "max_amplitude_V")
        if limit is None:
            return None
        plan.check_source_limit(drive, limit)
        return f"chirp {plan.excitation.amplitude_V:g} V peak <= source limit {float(limit):g} V"

    checker.run("chirp source limit", source_limit, safety=True,
                unchecked="the chirp source's backend declares no max_amplitude_V; checked when the rig is opened")

    def budget() -> str | None:
        amplifier = offline("amplifier")
        if amplifier is None:
            return None
        used = amplifier.check_waveform(drive, fs)
        limits = getattr(amplifier, "budget", None)
        limit_text = "" if limits is None else f" (limit {limits.output_limit_V:g} V)"
        current_limit = getattr(limits, "current_limit_A", None)
        current_text = ("" if not used.peak_current_A else
                        f", capacitive current {used.peak_current_A * 1e3:.3g} mA"
                        + ("" if current_limit is None else f" (limit {current_limit * 1e3:.3g} mA)"))
        return (f"{used.peak_input_V:.3g} V in x gain {amplifier.gain:g} = {used.peak_output_V:.4g} V at the "
                f"bimorph{limit_text}{current_text}")

    amplifier_backend = config.roles["amplifier"].backend if "amplifier" in config.roles else "none"
    checker.run("voltage and current budget", budget, safety=True,
                unchecked=f"amplifier backend {amplifier_backend!r} is not configuration-only; checked before "
                          "the first output")

    def travel() -> str | None:
        stage = offline("scan_stage")
        if stage is not None:
            limits = stage.limits_m
        else:
            lo, hi = setting("scan_stage", "x_min_m"), setting("scan_stage", "x_max_m")
            if lo is None or hi is None:
                return None
            limits = (lo, hi)
        lo, hi = plan.check_travel(limits)
        return (f"{plan.n_points} point{'s' if plan.n_points != 1 else ''} {min(plan.x_m) * 1e3:.1f} .. {max(plan.x_m) * 1e3:.1f} mm within "
                f"{lo * 1e3:.1f} .. {hi * 1e3:.1f} mm")

    checker.run("stage travel", travel, safety=True,
                unchecked="the stage's backend declares no x_min_m/x_max_m; checked when the rig is opened")

    def monitor_range() -> str | None:
        amplifier, daq = offline("amplifier"), offline("daq")
        range_V = daq.read_state().get("monitor_range_V") if daq is not None else setting("daq", "monitor_range_V")
        if amplifier is None or range_V is None:
            return None
        peak = float(abs(drive).max()) * amplifier.gain * amplifier.monitor_ratio
        if peak > float(range_V):
            raise SafetyLimitError(f"the amplifier monitor would reach {peak:.3g} V, beyond the DAQ's monitor "
                                   f"range {float(range_V):g} V: the drive reference would clip; lower "
                                   "excitation.amplitude_V or raise [daq] monitor_range_V")
        return f"monitor peak {peak:.3g} V within the DAQ's +-{float(range_V):g} V"

    checker.run("drive monitor range", monitor_range,
                unchecked="needs a configuration-only amplifier and the DAQ's monitor_range_V")

    def source_memory() -> str | None:
        limit = setting("chirp_source", "max_points")
        if limit is None:
            return None
        n = plan.acquisition.n_samples
        if n > int(limit):
            raise ConfigError(f"the drive record has {n} samples, more than the generator's arbitrary-waveform "
                              f"memory max_points = {int(limit)}", file=str(config.path),
                              key="chirp_source.max_points", value=int(limit),
                              allowed=f"a shorter acquisition.record_s or lower fs_Hz (<= {int(limit)} samples)")
        return f"{n} samples <= arbitrary-waveform memory {int(limit)}"

    checker.run("source record length", source_memory, unchecked="the source declares no max_points")

    def tension_range() -> str | None:
        calibration = setting("load_cell", "calibration")
        capacity = calibration.get("capacity_N") if isinstance(calibration, Mapping) else None
        if capacity is None:
            return None
        top = max(plan.tensions_N)
        if top > float(capacity):
            raise SafetyLimitError(f"tension {top:g} N exceeds the load cell's capacity {float(capacity):g} N "
                                   "([load_cell.calibration] capacity_N)")
        return f"tensions up to {top:g} N within the load cell's {float(capacity):g} N"

    checker.run("load-cell capacity", tension_range, safety=True, unchecked="no capacity_N in the calibration")

    if session.control is not None:
        sizes = _control_checks(checker, session, config, offline, setting, built, context)
    else:
        sizes = _scan_sizes(session)

    def memory() -> str | None:
        physical = _physical_memory_bytes()
        if physical is None:
            return None
        if sizes.unit_worst_bytes > _MEMORY_FRACTION * physical:
            raise ConfigError(f"one {sizes.unit} keeps up to {_fmt_bytes(sizes.unit_worst_bytes)} in memory "
                              f"({sizes.what}), more than half of this machine's {_fmt_bytes(physical)}",
                              file=str(session.path) if session.path else None, key=sizes.key,
                              allowed=sizes.remedy)
        return f"up to {_fmt_bytes(sizes.unit_worst_bytes)} per {sizes.unit} of {_fmt_bytes(physical)}"

    checker.run(f"memory per {sizes.unit}", memory, unchecked="physical memory unknown on this system")

    def disk() -> str:
        expected, worst = sizes.expected_bytes, sizes.worst_bytes
        where = _existing_ancestor(Path(output_dir) if output_dir is not None else session.output_dir)
        free = shutil.disk_usage(where).free
        if expected > free:
            raise ConfigError(f"the archive needs about {_fmt_bytes(expected)} (every point first time), "
                              f"{where} has {_fmt_bytes(free)} free",
                              file=str(session.path) if session.path else None, key="session.output_dir",
                              allowed="a folder on a disk with more space (--out DIR)")
        return (f"archive about {_fmt_bytes(expected)} (up to {_fmt_bytes(worst)} with every retry); "
                f"{_fmt_bytes(free)} free in {where}")

    checker.run("archive size", disk)
    for instrument in built.values():
        try:
            instrument.close()
        except Exception:  # noqa: BLE001 - nothing was opened; a close failure must not hide the report
            log.debug("closing an offline-built instrument failed", exc_info=True)
    return OfflineReport(session=session, rig=config, checks=tuple(checker.checks),
                         estimated_duration_s=sizes.duration_s)
