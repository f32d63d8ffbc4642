"""Closed-loop sessions: the stand's controller designed for each block, run sample by sample on the DAQ.

For a session with a ``[control]`` table (:mod:`labstand.scan.control_plan`), :func:`run_session` calls
:func:`run_control_blocks` instead of scanning. Per tension block::

    design (labstand.control.design_for_stand: the LQG with the stand's chain, checked on the full model,
            today's design compared, verdict) -> controller.h5
    laser to the sensor point -> per test: fixed vibrometer range -> loop on the DAQ
            (excitation with the loop open, then the controller on or off) -> test_<iii>.h5 -> analysis

A test the watchdog stops (over-limit command, missed deadline) is archived with its reason, journalled
as ``watchdog``, and ends the session with the drive at 0 V (:class:`ControlLoopStopped`); a resume runs
the remaining tests with the block's stored controller.

Everything checkable is checked before anything moves (:func:`check_control`): the DAQ can close a
loop; the loop limits come from the amplifier's one voltage budget (a command limit above it is an
error, a missing one means the budget's own, never 'unlimited'); every excitation passes that budget;
the paper's initial condition needs a rig that can set one (the simulated rig).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from labstand.archive import SessionArchive, block_name, utc_now
from labstand.archive.loopfile import LoopRun, LoopTestRecord
from labstand.control.chain import SignalChain
from labstand.control.discrete import DiscreteLqg, LqgSpec, StandDesign, design_for_stand
from labstand.control.lqr import LqrWeights
from labstand.control.ringdown import decay_window, fit_decay, mode_pole
from labstand.control.runtime import LqgRuntime
from labstand.control.simulate import paper_disturbance, paper_displacement_m
from labstand.errors import ConfigError, InstrumentError, SafetyLimitError
from labstand.hal.loop import ClosedLoopAcquisition, LoopLimits, LoopRecord
from labstand.model import StripDesign, StripModel
from labstand.scan.capabilities import InitialCondition, SettleClock, find_capability
from labstand.scan.control_plan import ControlPlan, LoopTest
from labstand.scan.interrupt import checkpoint
from labstand.scan.measure import conditioning_low_pass
from labstand.scan.progress import Progress
from labstand.scan.session import Session
from labstand.scan.tension import TensionSetter
from labstand.signals.analog import LowPassSpec
from labstand.signals.chirp import burst_chirp
from labstand.signals.frf import estimate_frf

log = logging.getLogger(__name__)

#: The free decay is fitted from this long after the excitation ends: the anti-alias filter's own poles
#: (350 Hz, zeta 0.38 and 0.92) have died out by then [s].
FIT_DELAY_S = 0.01
#: The vibrometer range is chosen so that the predicted peak uses at most this many volts of its output.
RANGE_HEADROOM_V = 5.0
#: Coarser ranges tried when a test over-ranges or clips.
MAX_RANGE_RETRIES = 3
#: Bytes a loop run keeps per sample: velocity, drive monitor, command and excitation (float64), closed (bool).
LOOP_RUN_BYTES_PER_SAMPLE = 4 * 8 + 1


class ControlLoopStopped(InstrumentError):
    """The watchdog stopped a closed-loop test (the drive is at 0 V; the test and its reason are archived)."""


@dataclass(frozen=True)
class ControlCheck:
    """What :func:`check_control` established before anything moved."""

    limits: LoopLimits
    amplifier_gain: float
    low_pass: LowPassSpec | None
    initial_condition: InitialCondition | None


@dataclass(frozen=True)
class Program:
    """What one loop plays: the excitation [V at the amplifier input] and when the controller acts."""

    excitation_V: np.ndarray
    closed: np.ndarray
    free_from: int

    @property
    def n_samples(self) -> int:
        return int(self.excitation_V.size)


def design_model(control: ControlPlan, tension_N: float) -> StripModel:
    """The nominal strip at the block's tension with the [control] actuator scale (the design model)."""
    base = StripDesign(tension_N=float(tension_N))
    return StripModel(replace(base, patch=replace(base.patch, actuator_scale=control.actuator_scale)),
                      control.design_elements)


def lqg_spec(control: ControlPlan) -> LqgSpec:
    return LqgSpec(weights=LqrWeights(q1=control.q1, q2=control.q2, r=control.r), n_modes=control.design_modes,
                   sensor_x_m=control.sensor_x_m, process_noise=control.process_noise,
                   measurement_noise=control.measurement_noise)


def sine_burst(f_Hz: float, cycles: int, amplitude_V: float, fs_Hz: float) -> np.ndarray:
    """``cycles`` periods of a sine at ``f_Hz`` under a Hann window (0 V at both ends) [V]."""
    n = int(round(cycles * fs_Hz / f_Hz)) + 1
    t = np.arange(n) / fs_Hz
    return amplitude_V * np.hanning(n) * np.sin(2 * np.pi * f_Hz * t)


def program_for(test: LoopTest, control: ControlPlan, excitation_V: np.ndarray | None) -> Program:
    """The loop of one test: the excitation played open-loop, then ``record_s`` with the controller on/off."""
    fs = control.fs_Hz
    if test.kind == "frf":
        n = excitation_V.size
        return Program(excitation_V=excitation_V, closed=np.full(n, test.controller_on), free_from=n)
    n_free = int(round(control.ring_down.record_s * fs))
    burst = np.zeros(0) if excitation_V is None else excitation_V
    excitation = np.concatenate([burst, np.zeros(n_free)])
    closed = np.zeros(excitation.size, dtype=bool)
    if test.controller_on:
        closed[burst.size:] = True
    return Program(excitation_V=excitation, closed=closed, free_from=burst.size)


def excitations(control: ControlPlan, plan_excitation: Any, model: StripModel) -> dict[str, np.ndarray]:
    """Every waveform the block's tests play, by key ('burst1', ..., 'chirp')."""
    out: dict[str, np.ndarray] = {}
    f = model.modes(control.design_modes).frequencies_Hz
    for m in control.burst_modes:
        out[f"burst{m}"] = sine_burst(float(f[m - 1]), control.ring_down.cycles, control.ring_down.amplitude_V,
                                      control.fs_Hz)
    if control.frf.enabled:
        out["chirp"] = burst_chirp(plan_excitation, control.fs_Hz, int(round(control.frf.record_s * control.fs_Hz)))
    return out


def _excitation_key(test: LoopTest) -> str | None:
    return {"burst": f"burst{test.mode}", "chirp": "chirp"}.get(test.excitation)


def block_programs(session: Session, tension_N: float) -> list[tuple[LoopTest, Program, int]]:
    """What one block at ``tension_N`` plays: per test its loop program and how many runs it makes."""
    control = session.control
    assert control is not None
    waves = excitations(control, session.plan.excitation, design_model(control, tension_N))
    out = []
    for test in control.tests():
        key = _excitation_key(test)
        runs = control.frf.averages if test.kind == "frf" else 1
        out.append((test, program_for(test, control, waves.get(key) if key else None), runs))
    return out


def check_loop_daq(daq: Any, file: str) -> None:
    """The DAQ can close a loop (hardware-timed single point); ConfigError if not."""
    if not isinstance(daq, ClosedLoopAcquisition):
        raise ConfigError("this rig's DAQ cannot run a closed loop (it needs hardware-timed single point)",
                          file=file, key="control", value=type(daq).__name__,
                          allowed="a DAQ backend with run_loop: nidaq or sim")


def loop_limits(control: ControlPlan, budget: Any, file: str) -> LoopLimits:
    """The watchdog's limits from the amplifier's voltage budget and ``control.max_command_V``.

    Raises
    ------
    SafetyLimitError
        No budget (no limit can be derived: never 'unlimited'), or a command limit beyond it.
    """
    if budget is None:
        raise SafetyLimitError("the amplifier declares no voltage budget, so no loop limit can be derived from it; "
                               "nothing is energized")
    try:
        return LoopLimits.from_budget(budget, control.fs_Hz, control.max_command_V,
                                      max_late_samples=control.max_late_samples)
    except SafetyLimitError as exc:
        raise SafetyLimitError(f"{file}: key 'control.max_command_V': {exc}") from exc


def check_loop_rate(control: ControlPlan, amplifier_gain: float, low_pass: LowPassSpec | None, file: str) -> None:
    """The loop rate suits the anti-alias filter (its cutoff below the loop's Nyquist frequency)."""
    try:
        SignalChain(fs_Hz=control.fs_Hz, amplifier_gain=float(amplifier_gain), low_pass=low_pass)
    except ConfigError as exc:
        raise ConfigError(f"the loop rate does not suit the rig's anti-alias filter: {exc.reason}", file=file,
                          key="control.fs_Hz", value=control.fs_Hz, allowed=exc.allowed) from exc


def check_vibrometer_range(control: ControlPlan, ranges_m_s_per_V: Any, file: str) -> None:
    """A fixed ``control.vibrometer_range_mm_s_per_V`` is one of the vibrometer's ranges (none fixed: nothing)."""
    if control.vibrometer_range_mm_s_per_V is None:
        return
    wanted = control.vibrometer_range_mm_s_per_V * 1e-3
    ranges = [float(r) for r in ranges_m_s_per_V]
    if not any(abs(r - wanted) <= 1e-6 * wanted for r in ranges):
        raise ConfigError("the vibrometer has no such range", file=file, key="control.vibrometer_range_mm_s_per_V",
                          value=control.vibrometer_range_mm_s_per_V,
                          allowed=", ".join(f"{r * 1e3:g}" for r in ranges) + " mm/s/V")


def check_initial_condition(control: ControlPlan, initial: InitialCondition | None, file: str) -> None:
    """The paper's initial condition is asked for only of a rig that can set one (a simulated strip)."""
    if control.ring_down.initial_condition and initial is None:
        raise ConfigError("the paper's initial condition w(0) = sin(3 pi x/L)/256 can only be set on a simulated "
                          "strip; on the stand excite with bursts", file=file,
                          key="control.ring_down.initial_condition", value=True, allowed="false on this rig")


def check_excitations(session: Session, limits: LoopLimits, check_drive: Callable[[np.ndarray, float], Any],
                      file: str) -> float:
    """Every waveform of every block's tests within the loop's command limit and through ``check_drive``
    (the amplifier's voltage budget). Returns the largest peak [V at the amplifier input]."""
    control = session.control
    assert control is not None
    largest = 0.0
    for tension in session.plan.tensions_N:
        for key, wave in excitations(control, session.plan.excitation, design_model(control, tension)).items():
            table = "control.ring_down.amplitude_V" if key.startswith("burst") else "excitation.amplitude_V"
            peak = float(np.max(np.abs(wave)))
            if peak > limits.max_command_V:
                raise SafetyLimitError(f"{file}: key '{table}': the {key} peaks at {peak:.4g} V, above the loop's "
                                       f"command limit {limits.max_command_V:.4g} V")
            try:
                check_drive(wave, control.fs_Hz)
            except SafetyLimitError as exc:
                raise SafetyLimitError(f"{file}: key '{table}': {exc}") from exc
            largest = max(largest, peak)
    return largest


def check_control(rig: Any, session: Session) -> ControlCheck:
    """Everything a closed-loop session needs from the rig, checked before anything moves or is energized
    (``labstand run --plan`` makes the same checks with what is known offline: labstand.scan.offline).

    Raises
    ------
    ConfigError
        The DAQ cannot close a loop; an initial condition on a rig that cannot set one; a vibrometer range
        the rig does not have; the anti-alias cutoff above the loop's Nyquist frequency.
    SafetyLimitError
        No voltage budget on the amplifier; a command limit or an excitation beyond it.
    """
    control = session.control
    assert control is not None
    file = str(session.path or "<session>")
    check_loop_daq(rig.daq, file)
    limits = loop_limits(control, getattr(rig.amplifier, "budget", None), file)
    low_pass = conditioning_low_pass(rig, "velocity")  # the anti-alias filter the controller sees
    check_loop_rate(control, float(rig.amplifier.gain), low_pass, file)
    if control.vibrometer_range_mm_s_per_V is not None:
        check_vibrometer_range(control, rig.vibrometer.available_ranges(), file)
    initial = find_capability(rig, InitialCondition)
    check_initial_condition(control, initial, file)
    check_excitations(session, limits, rig.check_drive, file)
    log.info("closed loop checked: %s", limits.describe())
    return ControlCheck(limits=limits, amplifier_gain=float(rig.amplifier.gain), low_pass=low_pass,
                        initial_condition=initial)


def _controller_from_archive(arrays: Mapping[str, np.ndarray], like: DiscreteLqg) -> DiscreteLqg:
    """The stored law (A, B, C, K, L) in a DiscreteLqg: a resumed session runs what it ran before."""
    plant = replace(like.plant, A=arrays["A"], B=arrays["B"], C=arrays["C"])
    return replace(like, plant=plant, K=arrays["K"], L=arrays["L"])


def _predicted_peak_m_s(test: LoopTest, model: StripModel, control: ControlPlan, gain: float,
                        program: Program) -> float:
    """The design model's open-loop peak velocity at the sensor in a test (what the vibrometer must hold)."""
    x = [control.sensor_x_m]
    if test.excitation == "initial":
        t = np.arange(int(0.2 * control.fs_Hz)) / control.fs_Hz
        _, v = model.free_response(paper_disturbance(model), np.zeros(model.n_dof), t)
        return float(np.abs(model.basis(x) @ v).max())
    v = model.time_response(program.excitation_V, control.fs_Hz, x, drive="amplifier", amplifier_gain=gain,
                            hold="zoh")
    return float(np.abs(v).max())


def _choose_range(vib: Any, peak_m_s: float, fixed_m_s_per_V: float | None) -> float:
    ranges = sorted(float(r) for r in vib.available_ranges())
    if fixed_m_s_per_V is not None:
        wanted = min(ranges, key=lambda r: abs(r - fixed_m_s_per_V))
    else:
        fits = [r for r in ranges if peak_m_s / r <= RANGE_HEADROOM_V]
        wanted = fits[0] if fits else ranges[-1]
    current = float(vib.get_range())
    return current if abs(current - wanted) <= 1e-9 * wanted else float(vib.set_range(wanted))


def _coarser(vib: Any, current: float) -> float | None:
    coarser = [r for r in sorted(float(r) for r in vib.available_ranges()) if r > current * (1 + 1e-9)]
    return float(vib.set_range(coarser[0])) if coarser else None


def _run(rig: Any, runtime: LqgRuntime, program: Program, sensitivity: float, limits: LoopLimits,
         timeout_s: float) -> LoopRecord:
    excitation, closed = program.excitation_V, program.closed

    def step(k: int, inputs: Mapping[str, float]) -> float:
        return runtime.step(inputs["velocity"] * sensitivity, bool(closed[k]), float(excitation[k]))

    runtime.reset()
    # where the controller does not act the command is the excitation, whatever the strip does
    planned = np.where(closed, np.nan, excitation)
    return rig.daq.run_loop(step, program.n_samples, limits.fs_Hz, limits=limits, timeout_s=timeout_s,
                            planned=planned)


def _loop_run(record: LoopRecord, program: Program, attempt: int, sensitivity: float) -> LoopRun:
    n = record.n_done
    inputs = record.inputs
    return LoopRun(velocity_V=inputs["velocity"].samples, drive_monitor_V=inputs["drive_monitor"].samples,
                   command_V=record.command_V, excitation_V=program.excitation_V[:n], closed=program.closed[:n],
                   stop=None if record.stop is None else record.stop.as_dict(), late_samples=record.late_samples,
                   compute_s_max=record.compute_s_max, compute_s_mean=record.compute_s_mean, attempt=attempt,
                   vibrometer_range_m_s_per_V=sensitivity)


def analyse_ring_down(run: LoopRun, fs_Hz: float, sensitivity: float, gain: float, free_from: int,
                      mode_frequencies_Hz: Mapping[int, float]) -> dict[str, Any]:
    """Fitted poles of the free decay and the damping of each mode asked; control voltage at the bimorph."""
    velocity = np.asarray(run.velocity_V) * sensitivity
    out: dict[str, Any] = {"free_from_sample": int(free_from)}
    start = free_from + int(round(FIT_DELAY_S * fs_Hz))
    if velocity.size - start >= 32:
        window = decay_window(velocity, start)
        poles = fit_decay(velocity[window], fs_Hz)
        out["fit_window_samples"] = [window.start, window.stop]
        modes = {}
        for mode, f in mode_frequencies_Hz.items():
            pole = mode_pole(poles, f)
            modes[str(mode)] = None if pole is None else pole.as_dict()
        out["modes"] = modes
    acting = np.asarray(run.closed, dtype=bool)
    pzt = np.asarray(run.command_V)[acting] * gain
    out["peak_voltage_V"] = float(np.abs(pzt).max()) if pzt.size else 0.0
    out["rms_voltage_V"] = float(np.sqrt(np.mean(pzt ** 2))) if pzt.size else 0.0
    out["peak_velocity_m_s"] = float(np.abs(velocity).max()) if velocity.size else 0.0
    return out


def frf_of_runs(runs: tuple[LoopRun, ...], fs_Hz: float, sensitivity: float):
    """H1 from the chirp (the excitation part of the command) to the velocity, over the complete runs."""
    full = [r for r in runs if r.stop is None]
    drive = np.vstack([r.excitation_V for r in full])
    response = np.vstack([np.asarray(r.velocity_V) * sensitivity for r in full])
    return estimate_frf(drive, response, fs_Hz, window="rectangular", drive_unit="V", response_units=("m/s",))


def analyse_frf(runs: tuple[LoopRun, ...], fs_Hz: float, sensitivity: float, gain: float,
                mode_frequencies_Hz: Mapping[int, float]) -> dict[str, Any]:
    est = frf_of_runs(runs, fs_Hz, sensitivity)
    mag = np.abs(est.H[0])
    peaks = {}
    for mode, f in mode_frequencies_Hz.items():
        sel = (est.f_Hz > 0.9 * f) & (est.f_Hz < 1.1 * f)
        if np.any(sel):
            i = int(np.argmax(np.where(sel, mag, -np.inf)))
            peaks[str(mode)] = {"frequency_Hz": float(est.f_Hz[i]), "magnitude_m_s_per_V": float(mag[i]),
                                "coherence": float(est.coherence[0][i])}
    acting = np.concatenate([np.asarray(r.closed, dtype=bool) for r in runs])
    control = np.concatenate([np.asarray(r.command_V) - np.asarray(r.excitation_V) for r in runs])[acting] * gain
    return {"averages": len([r for r in runs if r.stop is None]), "peaks": peaks,
            "peak_voltage_V": float(np.abs(control).max()) if control.size else 0.0,
            "rms_voltage_V": float(np.sqrt(np.mean(control ** 2))) if control.size else 0.0}


def run_test(rig: Any, test: LoopTest, *, control: ControlPlan, controller: DiscreteLqg, model: StripModel,
             check: ControlCheck, waves: Mapping[str, np.ndarray], block: str) -> LoopTestRecord:
    """One test: range, loop(s), analysis. Over-range or clipping repeats it one range coarser."""
    key = _excitation_key(test)
    wave = waves.get(key) if key else None
    program = program_for(test, control, wave)
    peak = _predicted_peak_m_s(test, model, control, check.amplifier_gain, program)
    fixed = None if control.vibrometer_range_mm_s_per_V is None else control.vibrometer_range_mm_s_per_V * 1e-3
    sensitivity = _choose_range(rig.vibrometer, peak, fixed)
    runtime = LqgRuntime(controller)
    n_runs = control.frf.averages if test.kind == "frf" else 1
    timeout = 2.0 + 2.0 / control.fs_Hz
    started = utc_now()
    kept: list[LoopRun] = []   # every loop run, the over-ranged attempts' too (data are kept)
    for attempt in range(MAX_RANGE_RETRIES + 1):
        runs = []
        over = False
        for _ in range(n_runs):
            checkpoint()
            if test.excitation == "initial":
                length = model.design.length_m
                check.initial_condition.set_initial_displacement(lambda x: paper_displacement_m(x, length))
            record = _run(rig, runtime, program, sensitivity, check.limits, timeout)
            runs.append(_loop_run(record, program, attempt, sensitivity))
            over = over or bool(rig.vibrometer.overrange()) or record.inputs["velocity"].clipped
            if record.stop is not None:
                break
        kept.extend(runs)
        if over and runs[-1].stop is None and fixed is None:
            coarser = _coarser(rig.vibrometer, sensitivity)
            if coarser is not None:
                log.info("%s over-ranged at %g m/s/V: again at %g m/s/V", test.label, sensitivity, coarser)
                sensitivity = coarser
                continue
        break
    freqs = {m: float(f) for m, f in enumerate(model.modes(control.design_modes).frequencies_Hz, start=1)}
    asked = freqs if test.excitation != "burst" else {test.mode: freqs[test.mode]}
    if test.kind == "frf":
        analysis = analyse_frf(tuple(runs), control.fs_Hz, sensitivity, check.amplifier_gain, freqs)
    else:
        analysis = analyse_ring_down(runs[0], control.fs_Hz, sensitivity, check.amplifier_gain, program.free_from,
                                     asked)
    analysis["over_range"] = bool(over)
    analysis["attempts"] = attempt + 1
    return LoopTestRecord(block=block, test=test.as_dict(), fs_Hz=control.fs_Hz,
                          vibrometer_range_m_s_per_V=sensitivity, amplifier_gain=check.amplifier_gain,
                          runs=tuple(kept), started_utc=started, finished_utc=utc_now(), analysis=analysis)


def design_block(session: Session, archive: SessionArchive, block: str, tension_N: float,
                 check: ControlCheck) -> tuple[StandDesign, DiscreteLqg, StripModel]:
    """The block's stand design, and the controller to run (the archived one when resuming)."""
    control = session.control
    assert control is not None
    model = design_model(control, tension_N)
    chain = SignalChain(fs_Hz=control.fs_Hz, amplifier_gain=check.amplifier_gain, low_pass=check.low_pass)
    design = design_for_stand(model, chain, lqg_spec(control), search=control.search_alternatives)
    controller = design.chosen.controller
    stored = archive.controller(block)
    if stored is None:
        archive.write_controller(block, tension_N=tension_N, fs_Hz=control.fs_Hz, arrays=controller.as_arrays(),
                                 design=design.as_dict())
    else:
        controller = _controller_from_archive(stored[0], controller)
    return design, controller, model


def control_todo(archive: SessionArchive, session: Session) -> dict[str, list[int]]:
    """Tests still to run per block."""
    tests = session.control.tests() if session.control else ()
    return {b: [t.index for t in tests if t.index not in archive.completed_tests(b)] for b in archive.blocks()}


def run_control_blocks(rig: Any, session: Session, archive: SessionArchive, setter: TensionSetter,
                       clock: SettleClock, meter: Progress, check: ControlCheck) -> dict[str, Any]:
    """Every block's design and its unfinished tests (counted on ``meter``); returns the session's
    ``control`` summary (:func:`session_summary`)."""
    control = session.control
    assert control is not None
    todo = control_todo(archive, session)
    tests = control.tests()
    blocks = []
    for tension in session.plan.tensions_N:
        block = block_name(tension)
        design, controller, model = design_block(session, archive, block, tension, check)
        if todo[block]:
            established = setter.set(tension, session.plan.tension_settle_s)
            archive.record_event("block_start", block=block, tension_N=tension,
                                 tension_reading_N=established.reading_N, method=established.method,
                                 first_point=0, resumed=len(todo[block]) < len(tests))
            rig.scan_stage.move_to(control.sensor_x_m)
            clock.sleep(session.plan.acquisition.settle_s)
            waves = excitations(control, session.plan.excitation, model)
            for index in todo[block]:
                test = tests[index]
                meter.start_point(f"{block} {test.label}")
                record = run_test(rig, test, control=control, controller=controller, model=model, check=check,
                                  waves=waves, block=block)
                archive.write_loop_test(record)
                meter.point_done(f"{block} {test.label}", record.status, 0)
                if record.stop is not None:
                    archive.record_event("watchdog", block=block, test_index=index, label=test.label,
                                         stop_kind=record.stop["kind"], sample=record.stop["sample"],
                                         reason=record.stop["reason"], drive_V=0.0)
                    stop = record.stop
                    raise ControlLoopStopped(f"{test.label}: the watchdog stopped the loop at sample {stop['sample']} "
                                             f"({stop['kind']}): {stop['reason']}; 0 V written",
                                             instrument="closed loop")
                clock.sleep(control.ring_down.settle_s)
        blocks.append(block_summary(block, tension, design, archive.loop_tests(block), control))
    return session_summary(blocks)


def measured_damping_ratio(records: list[LoopTestRecord], mode: int, on: bool) -> float | None:
    """The damping of ``mode`` from the tests with the controller on/off: its burst test first, else any."""
    found = []
    for r in records:
        t, a = r.test, r.analysis
        if t["kind"] != "ring_down" or bool(t["controller_on"]) != on or r.stop is not None:
            continue
        pole = (a.get("modes") or {}).get(str(mode))
        if pole is not None:
            found.append((t["excitation"] != "burst" or t["mode"] != mode, pole["damping_ratio"]))
    return min(found)[1] if found else None


def block_summary(block: str, tension_N: float, design: StandDesign, records: list[LoopTestRecord],
                  control: ControlPlan) -> dict[str, Any]:
    """Predicted against measured damping per design mode, voltages, today's design and its error."""
    check = design.chosen.check
    modes = []
    for k in design.controlled_modes:
        m = check.mode(k)
        measured, measured_open = measured_damping_ratio(records, k, True), measured_damping_ratio(records, k, False)
        today = design.today_damping_ratio(k)

        def rel(value: float | None) -> float | None:
            return None if value is None or measured is None else (value - measured) / measured

        no_chain = design.chosen_without_chain.mode(k).closed_damping_ratio
        modes.append({"mode": k, "frequency_Hz": m.open_frequency_Hz,
                      "open_loop_damping_ratio": m.open_damping_ratio,
                      "predicted_damping_ratio": m.closed_damping_ratio,
                      "measured_damping_ratio": measured,
                      "measured_open_loop_damping_ratio": measured_open,
                      "prediction_error_rel": rel(m.closed_damping_ratio),
                      "no_chain_predicted_damping_ratio": no_chain,
                      "no_chain_prediction_error_rel": rel(no_chain),
                      "today_predicted_damping_ratio": today,
                      "today_prediction_error_rel": rel(today)})
    on = [r for r in records if r.test["controller_on"]]
    return {"block": block, "tension_N": tension_N, "stable": check.stable,
            "spectral_radius": check.spectral_radius, "design": design.chosen.controller.spec.describe(),
            "design_label": design.chosen.label, "chain": design.chain.describe(), "verdict": design.verdict,
            "no_chain": {"what": "this controller evaluated on the full model without filter and delay",
                         "stable": design.chosen_without_chain.stable,
                         "spectral_radius": design.chosen_without_chain.spectral_radius},
            "today": {"what": "continuous LQR with the full state (labstand lqr); its LQG at the loop rate",
                      "lqg_stable_without_chain": design.ideal_predicted.stable,
                      "lqg_stable_with_chain": design.ideal_actual.stable},
            "peak_voltage_V": max((r.analysis.get("peak_voltage_V", 0.0) for r in on), default=0.0),
            "rms_voltage_V": max((r.analysis.get("rms_voltage_V", 0.0) for r in on), default=0.0),
            "actuator_scale": control.actuator_scale, "modes": modes,
            "tests": [{**r.test, "status": r.status, "stop": r.stop} for r in records]}


def session_summary(blocks: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``control`` object of ``labstand run --json``: the first block's figures at the top level."""
    if not blocks:
        return {}
    first = blocks[0]
    return {"stable": all(b["stable"] for b in blocks), "peak_voltage_V": max(b["peak_voltage_V"] for b in blocks),
            "rms_voltage_V": max(b["rms_voltage_V"] for b in blocks), "modes": first["modes"],
            "verdict": first["verdict"], "blocks": blocks}


def control_lines(summary: Mapping[str, Any]) -> list[str]:
    """The closed-loop summary for people (``labstand run`` without --json)."""
    lines = [f"closed loop: {'stable' if summary.get('stable') else 'UNSTABLE'} on the full model with the chain; "
             f"peak {summary.get('peak_voltage_V', 0.0):.3g} V, RMS {summary.get('rms_voltage_V', 0.0):.3g} V at the "
             f"bimorph"]

    def pct(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.2f} %"

    for m in summary.get("modes", []):
        def off(key: str) -> str:
            value = m.get(key)
            return "" if value is None else f" ({100 * value:+.1f} %)"

        lines.append(f"  mode {m['mode']} ({m['frequency_Hz']:.1f} Hz): open {pct(m['open_loop_damping_ratio'])}, "
                     f"measured open {pct(m['measured_open_loop_damping_ratio'])}; closed: predicted "
                     f"{pct(m['predicted_damping_ratio'])}, measured {pct(m['measured_damping_ratio'])}"
                     + off("prediction_error_rel") + f"; without filter and delay predicted "
                     f"{pct(m['no_chain_predicted_damping_ratio'])}" + off("no_chain_prediction_error_rel")
                     + f"; today's LQR {pct(m['today_predicted_damping_ratio'])}" + off("today_prediction_error_rel"))
    if summary.get("verdict"):
        lines.append(f"  {summary['verdict']}")
    return lines
