"""One simulated world shared by every simulated role of a rig: the strip, the signal chain, the clock.

The world holds the physical state (true strip and its tension, laser spot, drive waveform, vibrometer
range) and produces what the DAQ would sample in one burst:

    drive u (DAQ rate) ─► linear hold at ``oversample``·fs ─► amplifier ×gain, clipped at its output limit
      ├─► monitor = output × monitor_ratio + noise ─────────────────────────────► low-pass ─► DAQ (range, bits)
      └─► StripModel.time_response at the laser spot ─► + vibrometer noise, dropouts ─► /range, clip ±10 V
                                                                                 ─► low-pass ─► DAQ (range, bits)

The strip and the filter run on the fine grid and the DAQ takes every ``oversample``-th sample, so the
same analog filter sits in both channels and cancels in H1, as on the real rig. Every random draw comes
from the world's one ``numpy.random.Generator``; every action advances the virtual clock.
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from labstand.errors import InstrumentError, InstrumentTimeout
from labstand.hal.records import BurstRecord, Channel
from labstand.model import StripModel
from labstand.sim.clock import VirtualClock
from labstand.sim.config import (AmplifierConfig, ChirpConfig, DaqConfig, FaultScript, LoadCellConfig,
                                 StageConfig, VibrometerConfig, WorldConfig)
from labstand.sim.filters import discretise

log = logging.getLogger(__name__)

_MODEL_CACHE_SIZE = 8
_RESPONSE_CACHE_SIZE = 4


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
        self._responses: OrderedDict[tuple[Any, ...], np.ndarray] = OrderedDict()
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

    def _velocity(self, model: StripModel, pzt_V: np.ndarray, fs_Hz: float) -> np.ndarray:
        """Noise-free velocity at the spot; bursts repeat the same drive, so the last few are cached."""
        digest = hashlib.blake2b(pzt_V.tobytes(), digest_size=16).digest()
        key = (id(model), self._model_tension_N, self.laser_x_m, fs_Hz, pzt_V.size, digest)
        cached = self._responses.get(key)
        if cached is None:
            cached = model.time_response(pzt_V, fs_Hz, [self.laser_x_m], drive="pzt", hold="foh",
                                         n_modes=self.config.n_modes)[0]
            self._responses[key] = cached
            while len(self._responses) > _RESPONSE_CACHE_SIZE:
                self._responses.popitem(last=False)
        return cached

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
        daq, amp, vib = self.daq, self.amplifier, self.vibrometer
        self.clock.advance(daq.overhead_s)
        t_start = self.clock.now_s()
        self.burst_count += 1
        burst = self.burst_count
        r = self.config.oversample
        fine_fs = r * fs_Hz
        n_fine = (n - 1) * r + 1
        u_fine = np.interp(np.arange(n_fine) / r, np.arange(n), u)

        # the amplifier: gain, then its output stage saturates
        wanted = amp.gain * u_fine
        out = np.clip(wanted, -amp.output_limit_V, amp.output_limit_V)
        amp_clipped = bool(np.any(np.abs(wanted) > amp.output_limit_V))
        if amp_clipped:
            log.warning("sim amplifier clipped: wanted %.4g V, limit %.4g V", np.max(np.abs(wanted)),
                        amp.output_limit_V)

        # the strip and the vibrometer
        velocity = self._velocity(self.model(), out, fine_fs)
        noise_std = vib.noise_density_m_s_per_rtHz * np.sqrt(fine_fs / 2.0)
        volts = (velocity + noise_std * self.rng.standard_normal(n_fine)) / self.range_m_s_per_V
        if self.vibrometer.faults.overrange_at_move == self.move_count and self._overrange_left > 0:
            self._overrange_left -= 1
            volts = volts * vib.faults.overrange_gain
            self.record_fault("vibrometer", "vibrometer_overrange", burst=burst, move=self.move_count,
                              gain=vib.faults.overrange_gain)
        dropouts = self._dropouts(volts, fine_fs, burst)
        overrange = bool(np.any(np.abs(volts) > vib.full_scale_V))
        volts = np.clip(volts, -vib.full_scale_V, vib.full_scale_V)
        self.overrange_flag = overrange

        monitor = out * amp.monitor_ratio
        monitor = monitor + amp.monitor_noise_V_per_rtHz * np.sqrt(fine_fs / 2.0) * self.rng.standard_normal(n_fine)

        analog = np.vstack([monitor, volts])
        if daq.filter.enabled:
            analog = discretise(daq.filter, float(fine_fs)).apply(analog)
        sampled = analog[:, ::r]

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
                "range_m_s_per_V": self.range_m_s_per_V, "moves": self.move_count, "bursts": self.burst_count,
                "drive_armed": self.drive_armed, "faults": [e.as_dict() for e in self.fault_log],
                "last_burst": dict(self.last_burst)}


def _daq_channel(name: str, x: np.ndarray, range_V: float, bits: int) -> Channel:
    """What a DAQ input of ±``range_V`` with ``bits`` resolution records of the analog signal ``x``."""
    step = 2.0 * range_V / 2 ** bits
    q = np.round(np.clip(x, -range_V, range_V) / step) * step
    q = np.clip(q, -range_V, range_V)
    clipped = bool(np.max(np.abs(q)) >= 0.999 * range_V)
    return Channel(name=name, unit="V", range=(-range_V, range_V), samples=q, clipped=clipped)
