"""One commissioning burst: the whole chain once, at one point, archived like a one-point session.

:func:`commission_burst` is ``labstand burst``. Order of events::

    open rig -> read tension and stage position (nothing moves) -> build the one-point plan
    -> plan.check(rig): travel, source limit, voltage/current budget -> ask the operator
    -> move (only if asked for) -> load the chirp -> [auto-range] -> bursts -> FRF -> quality gate
    -> one-point archive (the normal format) -> rig safe (drive at 0 V) and closed

The figure (traces, |H1|, coherence) is drawn by :func:`labstand.report.burst.burst_figure` into
``BurstResult.figure`` (``labstand burst`` does), so this module stays below the report.

It measures with the range the vibrometer is set to (``auto_range`` to let it pick one), so an
over-range or a clipping input shows instead of being ranged away; the levels of every channel are
reported against its input range.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from labstand.archive import ArchivePlan, SessionArchive, block_name
from labstand.archive.records import Attempt, PointRecord
from labstand.errors import ConfigError, LabstandError
from labstand.hal.records import BurstRecord
from labstand.hal.safety import BudgetReport
from labstand.rig import Rig
from labstand.scan.capabilities import (Reseedable, WallClock, find_capability, find_clock, simulated_roles,
                                        simulation_of)
from labstand.scan.interrupt import deferred_ctrl_c
from labstand.scan.measure import auto_range, measure_attempt, monitor_conditioning
from labstand.scan.plan import ScanPlan
from labstand.scan.runner import default_archive_dir
from labstand.scan.session import Session, make_session

log = logging.getLogger(__name__)

#: File name of the burst figure inside the archive.
BURST_FIGURE = "burst.png"


class NotConfirmedError(LabstandError):
    """The operator did not confirm energizing the bimorph: nothing was moved or energized."""


@dataclass(frozen=True)
class ChannelLevel:
    """The largest sample of one DAQ channel over the bursts against its input range.

    Attributes
    ----------
    name : str
    unit : str
    peak : float
        max |sample| over every burst, in ``unit``.
    full_scale : float
        max(|low|, |high|) of the input range, in ``unit``.
    clipped : bool
        Some sample reached the range in some burst.
    """

    name: str
    unit: str
    peak: float
    full_scale: float
    clipped: bool

    @property
    def fraction(self) -> float:
        return self.peak / self.full_scale if self.full_scale > 0 else float("nan")


@dataclass(frozen=True)
class BurstResult:
    """What one commissioning burst measured.

    Attributes
    ----------
    archive : Path
        The one-point session archive.
    plan : ScanPlan
        The one-point plan that was measured.
    record : PointRecord
        The point as archived (one attempt; status ``ok`` or ``failed`` with the gate's reason).
    budget : BudgetReport
        Use of the voltage and current budget by the drive.
    levels : tuple of ChannelLevel
        Every DAQ channel against its range.
    sensitivity_m_s_per_V : float
        Vibrometer range used, m/s per V.
    monitor_tolerance : float or None
        The amplifier's monitor tolerance (relative RMS), when it tells.
    simulated : bool or str
        True (simulated rig), False (real instruments) or ``"mixed"`` (as the archive records it).
    moved_from_m : float or None
        Stage position before the burst when the stage was moved, else None.
    """

    archive: Path
    plan: ScanPlan
    record: PointRecord
    budget: BudgetReport
    levels: tuple[ChannelLevel, ...]
    sensitivity_m_s_per_V: float
    monitor_tolerance: float | None
    simulated: bool | str
    moved_from_m: float | None

    @property
    def attempt(self) -> Attempt:
        return self.record.attempts[0]

    @property
    def x_m(self) -> float:
        return self.record.x_m

    @property
    def monitor_ok(self) -> bool:
        return bool(self.attempt.quality["monitor_ok"])

    @property
    def overrange(self) -> bool:
        return bool(self.attempt.quality["overrange_bursts"])

    @property
    def clipped(self) -> tuple[str, ...]:
        text = str(self.attempt.quality["clipped_channels"])
        return tuple(c for c in text.split(",") if c)

    @property
    def peak_velocity_m_s(self) -> float:
        return float(np.max(np.abs(self.attempt.bursts.velocity_m_s)))

    @property
    def figure(self) -> Path:
        """Where ``labstand burst`` draws the figure (:func:`labstand.report.burst.burst_figure`)."""
        return self.archive / BURST_FIGURE

    def summary(self) -> str:
        """The text an operator reads: levels against ranges, budget, monitor, over-range, clipping, gate."""
        a, q = self.attempt, self.attempt.quality
        ex, acq = self.plan.excitation, self.plan.acquisition
        lines = [f"burst at x = {self.x_m * 1e3:.1f} mm ({ {True: 'simulated', False: 'real'}.get(self.simulated, 'mixed')} rig): "
                 f"{acq.averages} burst(s), {ex.f_start_Hz:g}-{ex.f_stop_Hz:g} Hz chirp, "
                 f"{self.budget.peak_input_V:.3g} V in, {self.budget.peak_output_V:.4g} V at the bimorph, "
                 f"capacitive current {self.budget.peak_current_A * 1e3:.3g} mA"]
        lines.append(f"  {'channel':<14} {'peak':>12} {'range':>12} {'used':>6}  clipped")
        for level in self.levels:
            lines.append(f"  {level.name:<14} {level.peak:>10.4g} {level.unit:<1} {level.full_scale:>10.4g} "
                         f"{level.unit:<1} {100 * level.fraction:>5.1f}%  {'YES' if level.clipped else 'no'}")
        velocity = next((lv for lv in self.levels if lv.name == "velocity"), None)
        full_scale = (f" of {velocity.full_scale * self.sensitivity_m_s_per_V * 1e3:.4g} mm/s full scale"
                      if velocity is not None else "")
        lines.append(f"  velocity peak {self.peak_velocity_m_s * 1e3:.4g} mm/s{full_scale} "
                     f"(range {self.sensitivity_m_s_per_V * 1e3:g} mm/s/V)")
        tolerance = "" if self.monitor_tolerance is None else f" (tolerance {self.monitor_tolerance:.3g})"
        lines.append(f"  monitor check: {'ok' if self.monitor_ok else 'FAILED'}, gain x input vs monitor "
                     f"rel. error {q['monitor_error_rel_max']:.3g}{tolerance}, implied gain "
                     f"{q['monitor_gain_estimate']:.4g}")
        lines.append(f"  vibrometer over-range: {'YES in ' + str(q['overrange_bursts']) + ' burst(s)' if self.overrange else 'no'}"
                     f"; ADC clipping: {', '.join(self.clipped) if self.clipped else 'none'}")
        coherence = "n/a with one burst" if acq.averages < 2 else f"{a.min_coherence:.3f}"
        lines.append(f"  tension {a.tension_before_N:.3f} -> {a.tension_after_N:.3f} N; min coherence "
                     f"{self.plan.quality.band_Hz[0]:g}-{self.plan.quality.band_Hz[1]:g} Hz: {coherence}")
        lines.append(f"  quality gate: {'passed' if a.passed else 'FAILED: ' + a.reason}")
        lines.append(f"archive {self.archive} (one point)")
        return "\n".join(lines)


def _levels(records: list[BurstRecord]) -> tuple[ChannelLevel, ...]:
    out = []
    for channel in records[0].channels:
        chans = [r[channel.name] for r in records]
        out.append(ChannelLevel(name=channel.name, unit=channel.unit,
                                peak=max(float(np.max(np.abs(c.samples))) for c in chans),
                                full_scale=max(abs(channel.range[0]), abs(channel.range[1])),
                                clipped=any(c.clipped for c in chans)))
    return tuple(out)


def burst_plan(base: ScanPlan, *, x_m: float, tension_N: float, amplitude_V: float | None = None,
               averages: int | None = None) -> ScanPlan:
    """``base`` reduced to one point at ``x_m`` and one block at ``tension_N`` (validated again)."""
    excitation = base.excitation if amplitude_V is None else replace(base.excitation, amplitude_V=amplitude_V)
    acquisition = base.acquisition if averages is None else replace(base.acquisition, averages=averages)
    return replace(base, x_m=(float(x_m),), tensions_N=(float(tension_N),), excitation=excitation,
                   acquisition=acquisition, home_stage=False)


def commission_burst(rig_path: str | Path, *, session: Session | None = None, x_m: float | None = None,
                     amplitude_V: float | None = None, averages: int | None = None, auto_range_first: bool = False,
                     out: str | Path | None = None, confirm: Callable[[str], bool] = lambda text: True,
                     backends: Mapping[str, Callable[..., Any]] | None = None,
                     allowed_visa_libraries: Collection[str] = ()) -> BurstResult:
    """Fire one measurement's bursts through the whole chain and archive it as a one-point session.

    Parameters
    ----------
    rig_path : path
        The rig file.
    session : Session, optional
        Excitation, acquisition and quality gate (and the nominal tension) to use; default
        :class:`ScanPlan`'s defaults (the paper's chirp, 0.5 V) at the tension the load cell reads.
    x_m : float, optional
        Move the stage here first [m]; default: measure where the stage is (nothing moves).
    amplitude_V : float, optional
        Chirp peak at the amplifier input [V] (default the session's).
    averages : int, optional
        Bursts to fire (default the session's; coherence needs 2 or more).
    auto_range_first : bool
        Let the vibrometer range be chosen by trial bursts first (default: measure at its range).
    out : path, optional
        Archive directory (default ``<output_dir>/<name>_burst_<UTC time>``).
    confirm : callable
        Asked with a description of what will be energized; False stops with NotConfirmedError.
    allowed_visa_libraries : collection of str
        VISA libraries the rig file may name besides the standard ones (the command's ``--allow-visa-library``).

    Raises
    ------
    ConfigError, SafetyLimitError
        Before anything moves or is energized.
    NotConfirmedError
        The operator said no (nothing moved or energized).
    """
    base = session.plan if session is not None else ScanPlan()
    with Rig.open(rig_path, backends=backends, allowed_visa_libraries=allowed_visa_libraries) as rig, \
            deferred_ctrl_c():
        stage = rig.scan_stage
        here = float(stage.position_m())
        target = here if x_m is None else float(x_m)
        if session is not None:
            tension = session.plan.tensions_N[0]
        else:
            tension = round(float(rig.load_cell.read_tension_N()), 2)
            if not tension > 0:
                raise ConfigError("the load cell reads no tension; tension the strip, or give --session with "
                                  "a nominal tension", key="load_cell", value=tension, allowed="> 0 N")
        plan = burst_plan(base, x_m=target, tension_N=tension, amplitude_V=amplitude_V, averages=averages)
        check = plan.check(rig)            # travel, source limit, budget: before anything moves
        moving = x_m is not None and not np.isclose(target, here, rtol=0, atol=1e-9)
        text = (f"{plan.acquisition.averages} burst(s)"
                + (" after trial bursts that choose the vibrometer range" if auto_range_first else "")
                + f" of {plan.excitation.amplitude_V:g} V peak at the amplifier input = {check.budget.peak_output_V:.4g} V "
                f"at the bimorph, at x = {target * 1e3:.1f} mm"
                + (f" (the stage moves from {here * 1e3:.1f} mm)" if moving else " (the stage does not move)"))
        if not confirm(text):
            raise NotConfirmedError("not confirmed: nothing was moved or energized")
        sim_roles = simulated_roles(rig)
        simulated = simulation_of(rig.roles, sim_roles)
        clock = find_clock(rig) or WallClock()
        seedable = find_capability(rig, Reseedable)
        seed = session.seed if session is not None else None
        if seedable is not None and seed is not None:
            seedable.reseed(seed)
        name = f"{session.name if session is not None else Path(rig_path).stem}_burst"
        resolved = make_session(plan, rig_path, name=name, seed=seed,
                                output_dir=session.output_dir if session is not None else "runs",
                                description=f"commissioning burst with {Path(rig_path).name}")
        directory = Path(out) if out is not None else default_archive_dir(resolved)
        if moving:
            stage.move_to(target)
            clock.sleep(plan.acquisition.settle_s)
        command = plan.drive_waveform()
        rig.chirp_source.load(command, plan.acquisition.fs_Hz)
        ranging = 0
        if auto_range_first:
            sensitivity, ranging = auto_range(rig, plan)
        else:
            sensitivity = float(rig.vibrometer.get_range())
        records: list[BurstRecord] = []
        attempt = measure_attempt(rig, plan, tension, command, sensitivity, ranging, on_burst=records.append)
        rig.safe_state()                   # the drive at 0 V before anything is written
        record = PointRecord(block=block_name(tension), tension_nominal_N=tension, point_index=0, x_m=target,
                             status="ok" if attempt.passed else "failed",
                             reason="" if attempt.passed else f"1 attempt rejected; last: {attempt.reason}",
                             attempts=[attempt], selected_attempt=0)
        identities = {role: str(rig.get(role).identify()) for role in rig.roles}
        with SessionArchive.create(directory, session_config=resolved.config, rig_config=rig.config.snapshot(),
                                   seed=seed, simulated=simulated, simulated_roles=sim_roles, identities=identities,
                                   plan=ArchivePlan(x_m=plan.x_m, tensions_N=plan.tensions_N,
                                                    details=plan.as_dict())) as archive:
            archive.write_point(record)
        # the tolerance the gate held the monitor to (the amplifier's), read from one check of the first burst
        conditioned = monitor_conditioning(rig, plan.acquisition.fs_Hz)
        tolerance = rig.amplifier.check_monitor(conditioned(attempt.bursts.drive_command_V[0]),
                                                attempt.bursts.drive_monitor_V[0]).tolerance
    return BurstResult(archive=directory, plan=plan, record=record, budget=check.budget, levels=_levels(records),
                       sensitivity_m_s_per_V=sensitivity,
                       monitor_tolerance=None if tolerance is None else float(tolerance),
                       simulated=simulated, moved_from_m=here if moving else None)
