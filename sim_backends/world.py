"""One simulated world shared by every simulated role of a rig: the strip, the signal chain, the clock.

The world holds the physical state (true strip, its tension and its **vibration state**, laser spot,
drive waveform, vibrometer range) and produces what the DAQ would sample in one burst:

    drive u (DAQ rate) ─► linear hold at ``oversample``·fs ─► amplifier ×gain, clipped at its output limit
      ├─► monitor = output × monitor_ratio + noise ─────────────────────────────► low-pass ─► DAQ (range, bits)
      └─► the strip (ModalPlant) at the laser spot ─► + vibrometer noise, dropouts ─► /range, clip ±10 V
                                                                                 ─► low-pass ─► DAQ (range, bits)

The strip and the filter run on the fine grid and the DAQ takes every ``oversample``-th sample, so the
same analog filter sits in both channels and cancels in H1, as on the real rig. Every random draw comes
from the world's one ``numpy.random.Generator``; every action advances the virtual clock.

**Continuous time.** The strip is one state (complex modal states, :class:`labstand.model.plant.ModalPlant`)
integrated from the world's creation: a burst starts from whatever the strip still does from the last
one, and every pause (settle, stage move, ranging, DAQ overhead, tension settle) is its exact free decay
with the drive at 0 V. Moving the laser spot changes where the strip is observed, never its state. The
analog low-pass runs through a 25 ms pre-roll before each burst (its memory is < 5e-8 after 20 ms), so it
too carries what the strip does just before the burst. The modes' velocity is smooth and passes the
filter's first-order-hold discretisation exactly; the static residual's velocity r du/dt is a step at
every sample, so it passes as the filter's derivative applied to the (piecewise-linear) drive, exactly too. A tension change past the rebuild threshold
carries the displacement and velocity fields into the new model's modes. :meth:`SimWorld.stream`
advances the same state by any block of drive samples (one, for a closed loop) contiguously in time.

**Closed loop.** :meth:`SimWorld.run_loop` is the simulated NI single-point loop: per sample clock it
streams one sample with the DAC's hold (``hold="step"``: the value written at a clock holds until the next,
the strip then integrated with a zero-order hold, exactly), quantises both inputs, calls the controller,
lets the watchdog pass or stop its command, and holds the DAC (its range and resolution) from the next
clock; 0 V goes out when the loop ends. The same strip state, filter state, amplifier clipping, noise and
virtual clock as the bursts: one integrator.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from labstand.errors import InstrumentError, InstrumentTimeout
from labstand.hal.loop import LoopLimits, LoopRecord, LoopStep, LoopStop, Watchdog
from labstand.hal.records import BurstRecord, Channel
from labstand.model import StripModel
from labstand.model.plant import ModalPlant
from labstand.sim.clock import VirtualClock
from labstand.sim.config import (AmplifierConfig, ChirpConfig, DaqConfig, FaultScript, LoadCellConfig,
                                 StageConfig, VibrometerConfig, WorldConfig)
from labstand.sim.filters import discretise

log = logging.getLogger(__name__)

_MODEL_CACHE_SIZE = 8
#: How the strip is integrated between fine samples for each way the drive moves between DAQ samples.
_PLANT_HOLD = {"linear": "foh", "step": "zoh"}
#: Pre-roll at 0 V before a burst so the analog filters start in the state the strip puts them in, s.
PRE_ROLL_S = 0.025


@dataclass(frozen=True, eq=False)
class _Analog:
    """One simulated block at the fine rate, before the vibrometer's clip and the low-pass."""

    pzt_V: np.ndarray               # amplifier output (the bimorph's volts)
    pzt_prev_V: float               # its sample before the block
    monitor_V: np.ndarray           # monitor output with its noise
    vibrometer_modal_V: np.ndarray  # the modes' velocity and the vibrometer noise, in output volts
    residual_V_per_pzt_V: float     # static residual at the spot in vibrometer volts per (PZT V/s)
    fine_fs_Hz: float
    amplifier_clipped: bool

    def vibrometer_V(self) -> np.ndarray:
        """The whole vibrometer output at the samples (the residual's slope over the step before each)."""
        slope = np.diff(self.pzt_V, prepend=self.pzt_prev_V) * self.fine_fs_Hz
        return self.vibrometer_modal_V + self.residual_V_per_pzt_V * slope


@dataclass(frozen=True)
class FaultEvent:
    """One fault that fired (scripted or random), as recorded in ``SimWorld.fault_log``.

    Attributes
    ----------
    t_s : float
        Virtual time it fired, s.
    role : str
        Role that showed it (``"world"`` for the strip itself).
    kind : str
        ``"timeout"``, ``"stage_stall"``, ``"vibrometer_overrange"``, ``"laser_dropout"``,
        ``"tension_jump"``.
    detail : Mapping
        JSON-serializable facts (call number, positions, burst number …).
    """

    t_s: float
    role: str
    kind: str
    detail: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "role": self.role, "kind": self.kind, **dict(self.detail)}


class SimWorld:
    """The simulated strip, instruments' physical state, clock, random generator and fault log.

    Parameters
    ----------
    config : WorldConfig
        True strip, tension history, seed, internal oversampling.
    amplifier, vibrometer, load_cell, stage, daq, chirp : component configs
        Settings of each simulated instrument (defaults when a role is not simulated).

    Notes
    -----
    Keep one world per opened rig (``BackendContext.shared["sim"]``); nothing here is global, so two
    worlds never share state.
    """

    def __init__(self, config: WorldConfig | None = None, *, amplifier: AmplifierConfig | None = None,
                 vibrometer: VibrometerConfig | None = None, load_cell: LoadCellConfig | None = None,
                 stage: StageConfig | None = None, daq: DaqConfig | None = None,
                 chirp: ChirpConfig | None = None) -> None:
        self.config = config or WorldConfig()
        self.amplifier = amplifier or AmplifierConfig()
        self.vibrometer = vibrometer or VibrometerConfig()
        self.load_cell = load_cell or LoadCellConfig()
        self.stage = stage or StageConfig()
        self.daq = daq or DaqConfig()
        self.chirp = chirp or ChirpConfig()
        if self.config.oversample < 1:
            raise ValueError(f"oversample must be >= 1, got {self.config.oversample}")
        self.seed = int(self.config.seed)
        self.rng = np.random.default_rng(self.seed)
        self.clock = VirtualClock(self.config.start_time_s)
        self.fault_log: list[FaultEvent] = []
        # physical state
        self.laser_x_m = float(self.config.laser_x_m)
        self.range_m_s_per_V = self.vibrometer.initial_range_mm_s_per_V * 1e-3
        self.overrange_flag = False
        self.drive: tuple[np.ndarray, float] | None = None
        self.drive_armed = False
        self.move_count = 0
        self.burst_count = 0
        self.calls: dict[str, int] = {}
        self.last_burst: dict[str, Any] = {}
        self._overrange_left = self.vibrometer.faults.overrange_bursts
        self._jump_time_s: float | None = None
        # the tensioner: the set point and the moment creep starts from (moved by set_tension_N)
        self._tension_set_N = float(self.config.tension_N)
        self._creep_origin_s = float(self.config.start_time_s)
        self._models: OrderedDict[float, StripModel] = OrderedDict()
        self._model_tension_N: float | None = None
        # the strip's vibration state and the analog chain's memory, continuous from creation
        self._plant: ModalPlant | None = None
        self._plant_t_s: float | None = None                 # time of the last simulated sample (None: at rest)
        self._stream_next_t_s: float | None = None            # next DAQ sample time if contiguous
        self._stream_fs_Hz: float | None = None
        self._drive_prev_V = 0.0                              # last DAQ-rate drive sample (amplifier input)
        self._filter_state: np.ndarray | None = None
        self._slope_filter_state: np.ndarray | None = None
        self._basis_key: tuple[int, float] | None = None
        self._basis = np.zeros((1, 0))
        self.loop_clock_count = 0                             # closed-loop sample clocks since creation
        self.clock.on_advance(self._time_triggers)

    # -- faults --------------------------------------------------------------------------------
    def record_fault(self, role: str, kind: str, **detail: Any) -> FaultEvent:
        """Append a fault to the log (logged at WARNING, random ones at INFO) and return it."""
        event = FaultEvent(t_s=self.clock.now_s(), role=role, kind=kind, detail=MappingProxyType(detail))
        self.fault_log.append(event)
        # a scripted fault is news; the world's own random events (speckle dropouts) are routine
        level = logging.INFO if detail.get("scripted") is False else logging.WARNING
        log.log(level, "sim fault: %s %s at t=%.3f s %s", role, kind, event.t_s, detail)
        return event

    def faults_of(self, role: str) -> FaultScript:
        """The scripted faults of ``role``."""
        component = {"chirp_source": self.chirp, "amplifier": self.amplifier, "vibrometer": self.vibrometer,
                     "load_cell": self.load_cell, "scan_stage": self.stage, "daq": self.daq}.get(role)
        return component.faults if component is not None else FaultScript()

    def count_call(self, role: str, method: str, timeout_s: float) -> int:
        """Count one call of ``role``; raise the scripted InstrumentTimeout when its number comes up.

        The timed-out call costs ``timeout_s`` of virtual time, as a real serial timeout would.
        """
        n = self.calls.get(role, 0) + 1
        self.calls[role] = n
        if self.faults_of(role).timeout_at_call == n:
            self.clock.advance(timeout_s)
            self.record_fault(role, "timeout", call=n, method=method, timeout_s=timeout_s)
            raise InstrumentTimeout(f"no reply within {timeout_s:g} s (scripted fault at call {n})",
                                    instrument=f"SIM {role}", command=method)
        return n

    def note_move(self) -> int:
        """Count a stage move (1-based) and fire move-triggered faults; returns the move number."""
        self.move_count += 1
        k = self.move_count
        if self.config.tension_jump_at_move == k and self._jump_time_s is None and self.config.tension_jump_N:
            self._fire_jump(f"move {k}")
        if self.vibrometer.faults.overrange_at_move == k:
            self._overrange_left = self.vibrometer.faults.overrange_bursts
        return k

    def _fire_jump(self, trigger: str) -> None:
        self._jump_time_s = self.clock.now_s()
        self.record_fault("world", "tension_jump", delta_N=self.config.tension_jump_N, trigger=trigger,
                          tension_N=self.tension_N(), duration_s=self.config.tension_jump_duration_s)

    def _time_triggers(self, t_s: float) -> None:
        at = self.config.tension_jump_at_s
        if (at is not None and self._jump_time_s is None and self.config.tension_jump_N
                and t_s - self.config.start_time_s >= at):
            self._fire_jump(f"time {at:g} s")

    # -- the strip -----------------------------------------------------------------------------
    def tension_N(self, t_s: float | None = None) -> float:
        """True tension at virtual time ``t_s`` (default now), N: initial − creep + any jump that fired
        (and has not ended, for a jump of limited duration)."""
        t = self.clock.now_s() if t_s is None else float(t_s)
        c = self.config
        tension = self._tension_set_N
        if c.creep_N:
            tension -= c.creep_N * -np.expm1(-max(t - self._creep_origin_s, 0.0) / c.creep_time_constant_s)
        if self._jump_time_s is not None and t >= self._jump_time_s:
            lasting = c.tension_jump_duration_s is None or t < self._jump_time_s + c.tension_jump_duration_s
            tension += c.tension_jump_N if lasting else 0.0
        return float(tension)

    def model(self) -> StripModel:
        """The true strip model at the current tension (rebuilt only past the threshold, cached)."""
        tension = self.tension_N()
        if (self._model_tension_N is None
                or abs(tension - self._model_tension_N) > self.config.tension_rebuild_threshold_N):
            key = round(tension, 9)
            if key not in self._models:
                log.debug("building the true strip model at %.6g N", tension)
                self._models[key] = StripModel(self.config.design(tension), n_elements=self.config.n_elements)
                while len(self._models) > _MODEL_CACHE_SIZE:
                    self._models.popitem(last=False)
            self._model_tension_N = key
        return self._models[self._model_tension_N]

    @property
    def model_tension_N(self) -> float | None:
        """Tension of the model currently in use, N (None before the first burst)."""
        return self._model_tension_N

    # -- the strip's state ---------------------------------------------------------------------
    def plant(self, fine_fs_Hz: float, hold: str = "foh") -> ModalPlant:
        """The strip's state as a :class:`ModalPlant` of the current true model at ``fine_fs_Hz``.

        Rebuilt (the fields carried over) when the model changed with the tension, or the rate or the
        hold between fine samples ('foh' for a burst's linear hold, 'zoh' for the DAC's staircase) changed.
        """
        system = self.model().complex_modal_system(self.config.n_modes)
        plant = self._plant
        if plant is None:
            plant = ModalPlant(system, fine_fs_Hz, hold)
        elif plant.system is not system:
            log.debug("carrying the strip's state into the model at %.6g N", self._model_tension_N)
            plant = plant.transfer_to(system, fine_fs_Hz)
        if plant.fs_Hz != fine_fs_Hz or plant.hold != hold:
            other = ModalPlant(system, fine_fs_Hz, hold)
            other.set_state(plant.state)
            plant = other
        self._plant = plant
        return plant

    def strip_field(self) -> tuple[np.ndarray, np.ndarray]:
        """The true strip's displacement [m] and velocity [m/s] fields as FE coefficients of
        ``self.model()``, at the last simulated instant (zero before the first burst)."""
        if self._plant is None:
            n = self.model().n_dof
            return np.zeros(n), np.zeros(n)
        return self._plant.field()

    def strip_velocity_m_s(self, x_m: float | None = None) -> float:
        """True velocity at ``x_m`` (default the laser spot) at the last simulated instant, m/s."""
        x = self.laser_x_m if x_m is None else float(x_m)
        return float((self.model().basis([x]) @ self.strip_field()[1])[0])

    def _spot_basis(self) -> np.ndarray:
        """The FE basis at the laser spot (1, n_dof), cached per model and spot."""
        key = (id(self.model()), self.laser_x_m)
        if self._basis_key != key:
            self._basis_key = key
            self._basis = self.model().basis([self.laser_x_m]).toarray()
        return self._basis

    def _position_stream(self, t0_s: float, fs_Hz: float, hold: str = "linear") -> None:
        """Make the strip's state (and the analog filters') that of the instant before ``t0_s``.

        Contiguous with the last block: nothing to do. Otherwise the strip decays freely (drive at
        0 V) up to a pre-roll of PRE_ROLL_S, which runs the filters from rest so that they carry what
        the strip does before the burst, as the analog filter on the rig does. The drive holds its
        last value (0 V after a burst) through the pause, as an analog output does.
        """
        if (self._stream_next_t_s is not None and self._stream_fs_Hz == fs_Hz
                and abs(self._stream_next_t_s - t0_s) <= 1e-9 * max(1.0, abs(t0_s))):
            return
        dt = 1.0 / fs_Hz
        n_pre = int(math.ceil(PRE_ROLL_S * fs_Hz))
        if self._plant_t_s is not None:
            # the pre-roll cannot start before the last simulated instant (a burst right after another)
            n_pre = max(0, min(n_pre, int(math.floor((t0_s - self._plant_t_s) / dt + 1e-9)) - 1))
        plant = self.plant(self.config.oversample * fs_Hz, _PLANT_HOLD[hold])
        start_s = t0_s - (n_pre + 1) * dt
        if self._plant_t_s is None:  # at rest until now: nothing to decay
            self._plant_t_s = start_s
        plant.advance_free(max(0.0, start_s - self._plant_t_s))
        self._plant_t_s = max(self._plant_t_s, start_s)
        self._filter_state = None
        self._slope_filter_state = None
        self._stream_fs_Hz = fs_Hz
        if n_pre:  # the output holds its last value (0 V after a burst) through the pause
            self._simulate(np.full(n_pre, self._drive_prev_V), fs_Hz, hold)

    def _simulate(self, drive_V: np.ndarray, fs_Hz: float, hold: str = "linear") -> _Analog:
        """Advance the strip by ``drive_V`` (DAQ rate, contiguous with the last block): the analog
        signals at the fine rate, before faults, the vibrometer's clip and the low-pass.

        ``hold`` is how the drive goes from one DAQ sample to the next: 'linear' (a burst's smoothed
        output) or 'step' (the DAC's staircase: each value holds from its clock to the next one)."""
        r = self.config.oversample
        fine_fs = r * fs_Hz
        n = drive_V.size
        amp, vib = self.amplifier, self.vibrometer
        # fine samples k/r after the previous DAQ sample, k = 1 .. r n
        ext = np.concatenate([[self._drive_prev_V], drive_V])
        if hold == "linear":
            u_fine = np.interp(np.arange(1, r * n + 1) / r, np.arange(n + 1), ext)
        elif hold == "step":
            # the previous value until the clock, the new one from it on (a zero-order-hold plant holds
            # each fine sample over the step after it)
            u_fine = np.repeat(ext[:-1], r)
            u_fine[r - 1::r] = drive_V
        else:
            raise ValueError(f"hold must be 'linear' or 'step', got {hold!r}")
        wanted = amp.gain * u_fine
        out = np.clip(wanted, -amp.output_limit_V, amp.output_limit_V)
        clipped = bool(np.any(np.abs(wanted) > amp.output_limit_V))
        prev_out = self._plant.u_prev_V if self._plant is not None else 0.0
        block = self.plant(fine_fs, _PLANT_HOLD[hold]).advance(out)
        basis = self._spot_basis()
        modal = block.at(basis, residual=False)[0]
        residual = float(block.residual_at(basis)[0])
        noise_std = vib.noise_density_m_s_per_rtHz * np.sqrt(fine_fs / 2.0)
        modal_V = (modal + noise_std * self.rng.standard_normal(out.size)) / self.range_m_s_per_V
        monitor = out * amp.monitor_ratio
        monitor = monitor + amp.monitor_noise_V_per_rtHz * np.sqrt(fine_fs / 2.0) * self.rng.standard_normal(out.size)
        self._drive_prev_V = float(drive_V[-1]) if n else self._drive_prev_V
        self._plant_t_s += n / fs_Hz
        self._stream_next_t_s = self._plant_t_s + 1.0 / fs_Hz
        return _Analog(pzt_V=out, pzt_prev_V=prev_out, monitor_V=monitor, vibrometer_modal_V=modal_V,
                       residual_V_per_pzt_V=residual / self.range_m_s_per_V, fine_fs_Hz=fine_fs,
                       amplifier_clipped=clipped)

    def _condition(self, analog: _Analog, corrupted: np.ndarray | None = None) -> np.ndarray:
        """Both channels through the low-pass (its state carried), sampled at the DAQ instants.

        The vibrometer output is the modes' velocity plus the static residual's r du/dt; the filter
        takes the latter exactly as its derivative filter of the drive. ``corrupted`` replaces the
        whole vibrometer output (a dropout, an over-range clip): then it is filtered as it is.
        """
        r = self.config.oversample
        fine_fs = analog.fine_fs_Hz
        if corrupted is None:
            vib = analog.vibrometer_modal_V
        else:
            vib = corrupted
        if not self.daq.filter.enabled:
            if corrupted is None:
                vib = vib + analog.residual_V_per_pzt_V * np.diff(analog.pzt_V, prepend=analog.pzt_prev_V) * fine_fs
            return np.vstack([analog.monitor_V, vib])[:, r - 1::r]
        low_pass = discretise(self.daq.filter, float(fine_fs))
        filtered, self._filter_state = low_pass.apply_with_state(np.vstack([analog.monitor_V, vib]),
                                                                 self._filter_state)
        # the derivative filter runs on the drive always, so its state stays that of the drive
        slope_filter = discretise(self.daq.filter, float(fine_fs), derivative=True)
        slope, self._slope_filter_state = slope_filter.apply_with_state(analog.pzt_V, self._slope_filter_state)
        if corrupted is None:
            filtered[1] += analog.residual_V_per_pzt_V * slope
        return filtered[:, r - 1::r]

    def stream(self, drive_V: np.ndarray, fs_Hz: float, hold: str = "linear") -> np.ndarray:
        """Play ``drive_V`` (amplifier-input volts at ``fs_Hz``) from now, contiguously with the last
        streamed block; returns the analog monitor and velocity volts at the DAQ instants, (2, n).

        The building block of a sample-by-sample closed loop: a block of one sample is exact too.
        The clock advances by n / fs. The first sample is at the current time (after a pre-roll if the
        last block did not end just before it); no faults, no ADC (see :func:`quantise`). ``hold``:
        'linear' between samples, or 'step' (a DAC's staircase: each sample holds until the next clock).
        """
        u = np.atleast_1d(np.asarray(drive_V, dtype=float))
        if u.ndim != 1 or not (np.isfinite(fs_Hz) and fs_Hz > 0) or not np.all(np.isfinite(u)):
            raise ValueError(f"need a finite 1-D drive and fs_Hz > 0, got shape {u.shape}, {fs_Hz}")
        self._position_stream(self.clock.now_s(), float(fs_Hz), hold)
        analog = self._simulate(u, float(fs_Hz), hold)
        volts = analog.vibrometer_V()
        self.overrange_flag = bool(np.any(np.abs(volts) > self.vibrometer.full_scale_V))
        clip = self.vibrometer.full_scale_V
        sampled = self._condition(analog, np.clip(volts, -clip, clip) if self.overrange_flag else None)
        self.clock.advance(u.size / fs_Hz)
        return sampled

    # -- a closed loop, sample by sample -------------------------------------------------------
    @property
    def drive_output_V(self) -> float:
        """What the DAQ's analog output holds now, V at the amplifier input (0 V at rest and after a loop)."""
        return float(self._drive_prev_V)

    def set_initial_displacement(self, w_of_x: Callable[[np.ndarray], np.ndarray]) -> None:
        """Put the strip at rest in the displacement ``w_of_x(x_m) [m]`` now (the paper's experiment
        starts so): the field is projected on the true model and becomes the strip's state; the drive is 0 V."""
        model = self.model()
        w = model.project_displacement(w_of_x)
        # the state does not depend on the rate: the next stream rebuilds the plant at its own, carrying it
        plant = self.plant(self._plant.fs_Hz if self._plant is not None else 1.0)
        plant.reset()
        plant.q = plant.system.state_of_field(w, np.zeros_like(w))
        self._drive_prev_V = 0.0
        self._plant_t_s = self.clock.now_s()
        self._stream_next_t_s = None
        log.info("sim: strip set to a displacement of peak %.3g m at rest", float(np.abs(w).max()))

    def run_loop(self, step: LoopStep, n_samples: int, fs_Hz: float, *, limits: LoopLimits,
                 planned: np.ndarray | None = None) -> LoopRecord:
        """A hardware-timed single-point loop on the simulated DAQ, sample by sample in virtual time.

        Per clock k: the strip, the amplifier (clipping at its output limit), the vibrometer and the
        anti-alias filter advance to the sample instant with the DAC holding the value written at the
        last clock (a staircase); both inputs are quantised by the ADC; ``step`` computes the command; the
        watchdog passes it or stops the loop; the DAC (its range and resolution) holds it from clock k + 1.
        A scripted late clock (``[daq.faults] late_clock_at_sample``) is reported as the NI driver reports
        one. The loop ends with 0 V written (on every exit path).

        ``planned`` (optional, one per sample) is the command ``step`` will return where it does not depend
        on what it reads (the loop open: an excitation), NaN where it does. Such stretches are streamed as
        one block -- the same physics, the same ``step`` calls in order -- and each returned command is
        checked against its plan.
        """
        daq = self.daq
        n = int(n_samples)
        if n < 1 or abs(fs_Hz - limits.fs_Hz) > 1e-9 * fs_Hz:
            raise ValueError(f"need n_samples >= 1 and fs_Hz equal to the limits' {limits.fs_Hz} Hz, got {n}, {fs_Hz}")
        plan = np.full(n, np.nan) if planned is None else np.asarray(planned, dtype=float).reshape(-1)
        if plan.size != n:
            raise ValueError(f"planned has {plan.size} samples, the loop {n}")
        watchdog = Watchdog(limits)
        self.clock.advance(daq.overhead_s)
        t_start = self.clock.now_s()
        names = ("drive_monitor", "velocity")
        ranges = (daq.monitor_range_V, daq.velocity_range_V)
        rows = np.empty((n, 2))
        commands: list[float] = []
        stop: LoopStop | None = None
        written = self._drive_prev_V
        u_prev = written
        over = False
        done = 0
        late_at = daq.faults.late_clock_at_sample
        try:
            k = 0
            while k < n:
                counted = late_at == self.loop_clock_count + 1      # this sample's clock comes late
                if counted:
                    self.loop_clock_count += 1
                    self.record_fault("daq", "late_sample_clock", sample=k, clock=self.loop_clock_count)
                    stop = watchdog.clock(k, True)
                    if stop is not None:
                        break

                def clock_of(i: int) -> int:
                    return self.loop_clock_count + (i - k) + (0 if counted else 1)

                # samples k .. j-1 stream as one block when the commands of k .. j-2 are planned (and pass the
                # watchdog) and no clock among them comes late: each DAC value is known before anything is read
                j = k + 1
                while (j < n and np.isfinite(plan[j - 1]) and clock_of(j) != late_at
                       and watchdog.command(j - 1, plan[j - 1], plan[j - 2] if j - 1 > k else u_prev) is None):
                    j += 1
                drive = np.concatenate([[written], [_adc(float(u), daq.ao_range_V, daq.bits) for u in plan[k:j - 1]]])
                analog = self.stream(drive, fs_Hz, hold="step")
                over = over or self.overrange_flag
                for i in range(k, j):
                    if i > k or not counted:
                        self.loop_clock_count += 1
                    sample = [_adc(float(analog[c, i - k]), ranges[c], daq.bits) for c in range(2)]
                    rows[i] = sample
                    done = i + 1
                    u = float(step(i, dict(zip(names, sample))))
                    commands.append(u)
                    if i < j - 1 and abs(u - plan[i]) > 1e-9 * max(1.0, abs(plan[i])):
                        raise InstrumentError(f"the loop's step returned {u!r} V at sample {i}, not the {plan[i]!r} V "
                                              f"it planned", instrument="SIM daq")
                    stop = watchdog.command(i, u, u_prev)
                    if stop is not None:
                        break
                    written = _adc(u, daq.ao_range_V, daq.bits)  # the DAC: same range and resolution
                    u_prev = u
                if stop is not None:
                    break
                k = j
        finally:
            # 0 V goes out at the next clock, whatever ended the loop
            self.stream(np.array([0.0]), fs_Hz, hold="step")
        self.overrange_flag = over
        if stop is not None:
            log.warning("sim closed loop stopped (%s): %s", stop.kind, stop.reason)
        channels = tuple(_daq_channel(name, rows[:done, i], ranges[i], daq.bits) for i, name in enumerate(names))
        self.last_burst = {"loop": True, "t_start_s": t_start, "n_samples": done, "fs_Hz": float(fs_Hz),
                           "x_m": self.laser_x_m, "tension_N": self.tension_N(t_start), "vibrometer_overrange": over,
                           "stop": None if stop is None else stop.as_dict()}
        return LoopRecord(inputs=BurstRecord(fs_Hz=float(fs_Hz), channels=channels, t_start_s=t_start),
                          command_V=np.asarray(commands), n_requested=n, stop=stop,
                          late_samples=watchdog.late_samples)

    # -- one burst -----------------------------------------------------------------------------
    def acquire(self, n_samples: int, fs_Hz: float) -> BurstRecord:
        """Play the armed drive (or nothing) and sample monitor and velocity for ``n_samples`` at ``fs_Hz``.

        Returns
        -------
        BurstRecord
            Channels ``drive_out`` (only with a loop-back channel), ``drive_monitor`` and ``velocity``, in
            DAQ volts, with ranges and clipped flags as the real DAQ reports them. The clock advances by
            the DAQ overhead plus ``n_samples / fs_Hz``.
        """
        n = int(n_samples)
        if n < 2 or not fs_Hz > 0:
            raise ValueError(f"need n_samples >= 2 and fs_Hz > 0, got {n_samples}, {fs_Hz}")
        u = np.zeros(n)
        if self.drive is not None and self.drive_armed:
            drive, drive_fs = self.drive
            if drive.size != n or drive_fs != fs_Hz:
                raise InstrumentError(f"loaded drive has {drive.size} samples at {drive_fs} Hz but the burst asks "
                                      f"{n} at {fs_Hz} Hz", instrument="SIM daq")
            u = drive
        daq, vib = self.daq, self.vibrometer
        self.clock.advance(daq.overhead_s)
        t_start = self.clock.now_s()
        self.burst_count += 1
        burst = self.burst_count
        fine_fs = self.config.oversample * fs_Hz
        self._position_stream(t_start, float(fs_Hz))
        analog = self._simulate(u, float(fs_Hz))
        amp_clipped = analog.amplifier_clipped
        if amp_clipped:
            log.warning("sim amplifier clipped: wanted %.4g V, limit %.4g V",
                        np.max(np.abs(u)) * self.amplifier.gain, self.amplifier.output_limit_V)
        volts = analog.vibrometer_V()
        corrupted = False
        if self.vibrometer.faults.overrange_at_move == self.move_count and self._overrange_left > 0:
            self._overrange_left -= 1
            volts = volts * vib.faults.overrange_gain
            corrupted = True
            self.record_fault("vibrometer", "vibrometer_overrange", burst=burst, move=self.move_count,
                              gain=vib.faults.overrange_gain)
        dropouts = self._dropouts(volts, fine_fs, burst)
        overrange = bool(np.any(np.abs(volts) > vib.full_scale_V))
        self.overrange_flag = overrange
        corrupted = corrupted or overrange or dropouts > 0
        sampled = self._condition(analog, np.clip(volts, -vib.full_scale_V, vib.full_scale_V) if corrupted else None)

        channels = []
        if daq.loopback_channel is not None:
            channels.append(_daq_channel("drive_out", u, daq.ao_range_V, daq.bits))
        channels.append(_daq_channel("drive_monitor", sampled[0], daq.monitor_range_V, daq.bits))
        channels.append(_daq_channel("velocity", sampled[1], daq.velocity_range_V, daq.bits))
        self.clock.advance(n / fs_Hz)
        self.last_burst = {"burst": burst, "t_start_s": t_start, "n_samples": n, "fs_Hz": float(fs_Hz),
                           "x_m": self.laser_x_m, "tension_N": self.tension_N(t_start),
                           "amplifier_clipped": amp_clipped, "vibrometer_overrange": overrange,
                           "dropouts": dropouts, "daq_clipped": [c.name for c in channels if c.clipped]}
        return BurstRecord(fs_Hz=float(fs_Hz), channels=tuple(channels), t_start_s=t_start)

    def _dropouts(self, volts: np.ndarray, fine_fs: float, burst: int) -> int:
        """Replace stretches of the vibrometer output by demodulator garbage; returns how many."""
        vib = self.vibrometer
        segments: list[tuple[int, int]] = []
        if vib.dropout_rate_per_s > 0:
            count = int(self.rng.poisson(vib.dropout_rate_per_s * volts.size / fine_fs))
            length = max(1, int(round(vib.dropout_duration_s * fine_fs)))
            starts = self.rng.integers(0, volts.size, size=count)
            segments += [(int(s), length) for s in starts]
            for start in starts:
                self.record_fault("vibrometer", "laser_dropout", burst=burst, at_s=float(start / fine_fs),
                                  duration_s=vib.dropout_duration_s, scripted=False)
        if vib.faults.dropout_at_burst == burst:
            length = max(1, int(round(vib.faults.dropout_burst_s * fine_fs)))
            segments.append((volts.size // 4, length))
            self.record_fault("vibrometer", "laser_dropout", burst=burst, duration_s=vib.faults.dropout_burst_s,
                              scripted=True)
        for start, length in segments:
            stop = min(volts.size, start + length)
            volts[start:stop] = vib.dropout_noise_V * self.rng.standard_normal(stop - start)
        return len(segments)

    def set_tension_N(self, tension_N: float) -> None:
        """The tensioner (labstand.scan.TensionActuator): the lead screw is turned until the load cell
        reads ``tension_N``, as an operator would. The strip then truly carries ``tension_N`` minus the
        load cell's ``offset_N`` (its calibration error), which is what a model fit must find. The
        Kapton's creep restarts from this moment; a scripted tension jump that already fired stays."""
        target = float(tension_N)
        tension = target - self.load_cell.offset_N
        if not (np.isfinite(tension) and tension > 0):
            raise ValueError(f"tension must be a positive number of newtons, got {tension_N!r} "
                             f"(true tension {tension!r} N with the load cell offset)")
        self._tension_set_N = tension
        self._creep_origin_s = self.clock.now_s()
        log.info("sim tensioner: strip set to %.4g N", tension)

    # -- reporting -----------------------------------------------------------------------------
    def reseed(self, seed: int) -> None:
        """Restart the random generator from ``seed`` (a session may override the rig file's seed)."""
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)

    def faults_for(self, role: str) -> list[dict[str, Any]]:
        """The logged faults of one role, as dicts."""
        return [e.as_dict() for e in self.fault_log if e.role == role]

    def read_state(self) -> dict[str, Any]:
        """JSON-serializable snapshot of the world (truth included: this is a simulation)."""
        return {"seed": self.seed, "t_s": self.clock.now_s(), "tension_N": self.tension_N(),
                "model_tension_N": self._model_tension_N, "laser_x_m": self.laser_x_m,
                "strip_state_t_s": self._plant_t_s,
                "range_m_s_per_V": self.range_m_s_per_V, "moves": self.move_count, "bursts": self.burst_count,
                "drive_armed": self.drive_armed, "faults": [e.as_dict() for e in self.fault_log],
                "last_burst": dict(self.last_burst)}


def quantise(x: np.ndarray, range_V: float, bits: int) -> np.ndarray:
    """What a DAQ input of ±``range_V`` with ``bits`` resolution records of the analog signal ``x``."""
    step = 2.0 * range_V / 2 ** bits
    q = np.round(np.clip(x, -range_V, range_V) / step) * step
    return np.clip(q, -range_V, range_V)


def _adc(x: float, range_V: float, bits: int) -> float:
    """:func:`quantise` of one number (the loop's per-sample path, without numpy's overhead)."""
    step = 2.0 * range_V / 2 ** bits
    return min(max(round(min(max(x, -range_V), range_V) / step) * step, -range_V), range_V)


def _daq_channel(name: str, x: np.ndarray, range_V: float, bits: int) -> Channel:
    """The channel a DAQ input of ±``range_V`` with ``bits`` resolution records of ``x``."""
    q = quantise(x, range_V, bits)
    clipped = bool(np.max(np.abs(q)) >= 0.999 * range_V)
    return Channel(name=name, unit="V", range=(-range_V, range_V), samples=q, clipped=clipped)
