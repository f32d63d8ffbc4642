"""Simulated instruments: one class per ``labstand.hal`` role, all acting on one :class:`SimWorld`.

Every role counts its instrument calls (the ones a real device would answer over its link) so that a
scripted ``timeout_at_call = k`` makes the k-th of them raise InstrumentTimeout. Counted calls:
chirp source ``load/arm/fire/wait_done``; vibrometer ``get_range/set_range/overrange/signal_level``;
load cell ``read_tension_N/tare``; stage ``home/move_to/position_m/is_busy/stop``; DAQ ``acquire``.
The amplifier has no link (like the Trek) and nothing to time out.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from labstand.errors import InstrumentError, SafetyLimitError
from labstand.hal.base import InstrumentBase
from labstand.hal.loop import LoopLimits, LoopRecord, LoopStep
from labstand.hal.records import BurstRecord, MonitorCheck
from labstand.hal.safety import BudgetReport, VoltageBudget, check_source_waveform, compare_monitor
from labstand.sim.world import SimWorld

log = logging.getLogger(__name__)

#: Virtual time of one serial question and answer, s.
SERIAL_ROUND_TRIP_S = 0.01
#: Virtual time the simulated serial links wait before a timeout, s.
LINK_TIMEOUT_S = 1.0


class _SimInstrument(InstrumentBase):
    role = "instrument"
    label = "instrument"

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.closed = False

    def identify(self) -> str:
        return f"SIM {self.label} (labstand sim world seed={self.world.seed})"

    def _call(self, method: str, cost_s: float = SERIAL_ROUND_TRIP_S) -> None:
        if self.closed:
            raise InstrumentError("the instrument is closed", instrument=f"SIM {self.role}", command=method)
        self.world.count_call(self.role, method, LINK_TIMEOUT_S)
        self.world.clock.advance(cost_s)

    def _state(self, **state: Any) -> dict[str, Any]:
        return {"simulated": True, "seed": self.world.seed, "t_s": self.world.clock.now_s(),
                "calls": self.world.calls.get(self.role, 0), **state, "faults": self.world.faults_for(self.role)}

    def safe_state(self) -> None:
        """Nothing to make safe (overridden where something is driven or moves)."""

    def close(self) -> None:
        self.closed = True


class SimChirpSource(_SimInstrument):
    """ChirpSource playing on the simulated DAQ's clock (like the NI AO): the burst runs inside ``acquire``."""

    role, label = "chirp_source", "chirp source"

    @property
    def max_amplitude_V(self) -> float:
        return self.world.chirp.max_amplitude_V

    def read_state(self) -> dict[str, Any]:
        loaded = self.world.drive
        return self._state(armed=self.world.drive_armed, loaded_samples=int(loaded[0].size) if loaded else 0,
                           max_amplitude_V=self.world.chirp.max_amplitude_V)

    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        self._call("load")
        u = check_source_waveform(samples_V, fs_Hz, max_amplitude_V=self.world.chirp.max_amplitude_V,
                                  source="source")
        self.world.drive = (u, float(fs_Hz))
        self.world.drive_armed = False

    def arm(self) -> None:
        self._call("arm")
        if self.world.drive is None:
            raise InstrumentError("arm() before load()", instrument="SIM chirp source")
        self.world.drive_armed = True

    def fire(self) -> None:
        self._call("fire", 0.0)
        if not self.world.drive_armed:
            raise InstrumentError("fire() before arm()", instrument="SIM chirp source")

    def wait_done(self, timeout_s: float) -> None:
        self._call("wait_done", 0.0)
        if not self.world.drive_armed:
            raise InstrumentError("wait_done() before arm()", instrument="SIM chirp source")

    def safe_state(self) -> None:
        self.world.drive_armed = False

    def close(self) -> None:
        self.world.drive = None
        self.world.drive_armed = False
        super().close()


class SimAmplifier(_SimInstrument):
    """Amplifier role: the Trek's voltage budget for checks; the world clips the output at its limit."""

    role, label = "amplifier", "amplifier"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world)
        a = world.amplifier
        self.budget = VoltageBudget(gain=a.gain, amplifier_output_limit_V=a.output_limit_V,
                                    rated_voltage_V=a.rated_voltage_V, input_limit_V=a.input_limit_V,
                                    capacitance_F=a.capacitance_F, current_limit_A=a.current_limit_A,
                                    zero_tolerance_V=a.zero_tolerance_V,
                                    allow_missing_limits=a.allow_missing_limits)

    @property
    def gain(self) -> float:
        return self.budget.gain

    @property
    def monitor_ratio(self) -> float:
        return self.world.amplifier.monitor_ratio

    def identify(self) -> str:
        return (f"SIM amplifier gain {self.gain:g} V/V, limit {self.budget.output_limit_V:g} V "
                f"(labstand sim world seed={self.world.seed})")

    def read_state(self) -> dict[str, Any]:
        b = self.budget
        return self._state(gain=b.gain, output_limit_V=b.output_limit_V, clip_V=self.world.amplifier.output_limit_V,
                           input_limit_V=b.input_limit_V, current_limit_A=b.current_limit_A,
                           capacitance_F=b.capacitance_F, monitor_ratio=self.monitor_ratio,
                           last_burst_clipped=bool(self.world.last_burst.get("amplifier_clipped", False)))

    def check_waveform(self, samples_V: np.ndarray, fs_Hz: float) -> BudgetReport:
        return self.budget.check(samples_V, fs_Hz)

    def check_monitor(self, input_V: np.ndarray, monitor_V: np.ndarray) -> MonitorCheck:
        result = compare_monitor(input_V, monitor_V, gain=self.gain, monitor_ratio=self.monitor_ratio,
                                 tolerance=self.world.amplifier.monitor_tolerance)
        if not result.ok:
            log.warning("monitor disagrees with gain × input: rel. error %.3g > %.3g", result.rel_error,
                        result.tolerance)
        return result


class SimVibrometer(_SimInstrument):
    """VibrometerChannel: range with read-back, over-range of the last burst, signal level."""

    role, label = "vibrometer", "vibrometer"

    def read_state(self) -> dict[str, Any]:
        return self._state(range_m_s_per_V=self.world.range_m_s_per_V, overrange=self.world.overrange_flag,
                           decoder=self.world.vibrometer.decoder, low_pass=self.world.vibrometer.low_pass,
                           laser_x_m=self.world.laser_x_m)

    def available_ranges(self) -> tuple[float, ...]:
        return tuple(sorted(r * 1e-3 for r in self.world.vibrometer.ranges_mm_s_per_V))

    def get_range(self) -> float:
        self._call("get_range")
        return self.world.range_m_s_per_V

    def set_range(self, sensitivity_m_s_per_V: float) -> float:
        self._call("set_range")
        match = [r for r in self.available_ranges() if math.isclose(r, sensitivity_m_s_per_V, rel_tol=1e-6)]
        if not match:
            raise InstrumentError(f"no range of {sensitivity_m_s_per_V * 1e3:g} mm/s/V; available: "
                                  f"{[r * 1e3 for r in self.available_ranges()]} mm/s/V", instrument="SIM vibrometer")
        self.world.range_m_s_per_V = match[0]
        self.world.overrange_flag = False
        self._call("get_range")
        return self.world.range_m_s_per_V

    def overrange(self) -> bool:
        self._call("overrange")
        return self.world.overrange_flag

    def signal_level(self) -> float | None:
        self._call("signal_level")
        level = self.world.vibrometer.signal_level
        return level * 0.1 if self.world.last_burst.get("dropouts") else level


class SimLoadCell(_SimInstrument):
    """LoadCell: the world's true tension seen through offset, noise, display resolution and calibration."""

    role, label = "load_cell", "load cell"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world)
        self.zero_units = world.load_cell.zero_units

    def _reading_units(self) -> float:
        c = self.world.load_cell
        tension = self.world.tension_N() + c.offset_N + c.noise_N * float(self.world.rng.standard_normal())
        units = c.zero_units + tension / c.newtons_per_unit
        if c.resolution_units > 0:
            units = round(units / c.resolution_units) * c.resolution_units
        if c.capacity_N is not None and abs(tension) > c.capacity_N:
            raise InstrumentError(f"reading overflow: {tension:.4g} N exceeds the capacity {c.capacity_N:g} N",
                                  instrument="SIM load cell")
        return units

    def _tension(self, units: float) -> float:
        return self.world.load_cell.newtons_per_unit * (units - self.zero_units)

    def read_tension_N(self) -> float:
        self._call("read_tension_N", self.world.load_cell.read_time_s)
        return self._tension(self._reading_units())

    def tare(self) -> None:
        self._call("tare", self.world.load_cell.read_time_s)
        self.zero_units = self._reading_units()

    def read_state(self) -> dict[str, Any]:
        units = self._reading_units()
        return self._state(reading_units=units, tension_N=self._tension(units), zero_units=self.zero_units,
                           newtons_per_unit=self.world.load_cell.newtons_per_unit,
                           true_tension_N=self.world.tension_N())


class SimStage(_SimInstrument):
    """ScanStage: trapezoidal moves at the configured speed and acceleration, microstep resolution, stalls."""

    role, label = "scan_stage", "scan stage"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world)
        self.homed = False
        self.flag = "--"

    @property
    def limits_m(self) -> tuple[float, float]:
        return (self.world.stage.x_min_m, self.world.stage.x_max_m)

    def travel_time_s(self, distance_m: float) -> float:
        """Trapezoidal (or triangular) profile time for ``distance_m``, s, without settling."""
        s = self.world.stage
        d = abs(distance_m)
        if d == 0:
            return 0.0
        if d >= s.speed_m_s ** 2 / s.accel_m_s2:
            return d / s.speed_m_s + s.speed_m_s / s.accel_m_s2
        return 2.0 * math.sqrt(d / s.accel_m_s2)

    def _snap(self, x_m: float) -> float:
        s = self.world.stage
        steps = round((x_m - s.x_at_zero_m) / (s.direction * s.microstep_m))
        return s.x_at_zero_m + s.direction * steps * s.microstep_m

    def _travel(self, target_m: float, command: str) -> None:
        s = self.world.stage
        start = self.world.laser_x_m
        duration = self.travel_time_s(target_m - start)
        if duration > s.move_timeout_s:
            self.world.clock.advance(s.move_timeout_s)
            raise InstrumentError(f"move did not finish within {s.move_timeout_s:g} s", instrument="SIM scan stage",
                                  command=command)
        self.world.clock.advance(duration + s.settle_s)
        self.world.laser_x_m = target_m

    def home(self) -> None:
        self._call("home")
        self._travel(self._snap(self.world.stage.x_at_zero_m), "home")
        self.homed = True
        self.flag = "--"

    def move_to(self, x_m: float) -> None:
        self._call("move_to")
        lo, hi = self.limits_m
        if not lo <= x_m <= hi:
            raise SafetyLimitError(f"x = {x_m:.6g} m is outside the stage limits [{lo:.6g}, {hi:.6g}] m; "
                                   "nothing was moved")
        k = self.world.note_move()
        target = self._snap(x_m)
        faults = self.world.stage.faults
        if faults.stall_at_move == k:
            start = self.world.laser_x_m
            stop = self._snap(start + faults.stall_fraction * (target - start))
            self._travel(stop, f"move_to({x_m:.6g})")
            self.flag = "FS"
            self.world.record_fault("scan_stage", "stage_stall", move=k, target_m=target, stopped_at_m=stop)
            raise InstrumentError(f"stage stalled at x = {stop:.6g} m instead of {target:.6g} m (flag FS)",
                                  instrument="SIM scan stage", command=f"move_to({x_m:.6g})")
        self._travel(target, f"move_to({x_m:.6g})")
        self.flag = "--"

    def position_m(self) -> float:
        self._call("position_m")
        return self.world.laser_x_m

    def is_busy(self) -> bool:
        # moves block until idle, so between calls the simulated stage is never moving
        self._call("is_busy")
        return False

    def stop(self) -> None:
        self._call("stop")

    def safe_state(self) -> None:
        """Moves finish inside move_to, so there is never motion to stop."""

    def read_state(self) -> dict[str, Any]:
        return self._state(x_m=self.world.laser_x_m, busy=False, homed=self.homed, flag=self.flag,
                           moves=self.world.move_count, limits_m=list(self.limits_m))


#: Real roles a simulated DAQ can follow (``[daq] follow_real``).
FOLLOWABLE_ROLES: tuple[str, ...] = ("scan_stage", "vibrometer")


class RealFollower:
    """Before every burst of a simulated DAQ on a mixed rig, the world takes the state of the real
    instruments it follows: the laser spot is where the real stage is, the output scale is the range the
    real vibrometer reports. Without this the simulated velocity would ignore them (every point the same
    |H1|, a range change a silent scale error).

    Parameters
    ----------
    instruments : mapping
        The rig's instruments by role, filled while the rig opens (``BackendContext.instruments``).
    roles : sequence of str
        Which of :data:`FOLLOWABLE_ROLES` to follow.
    """

    def __init__(self, instruments: Mapping[str, Any], roles: Sequence[str]) -> None:
        self.instruments = instruments
        self.roles = tuple(roles)

    def _reading(self, role: str, value: Any, what: str) -> float:
        number = float(value)
        if not (math.isfinite(number) and (what != "range" or number > 0)):
            raise InstrumentError(f"the real {role} reports {what} {value!r}, which the simulated DAQ cannot follow",
                                  instrument="SIM DAQ")
        return number

    def __call__(self, world: SimWorld) -> None:
        if "scan_stage" in self.roles:
            world.laser_x_m = self._reading("scan_stage", self.instruments["scan_stage"].position_m(), "position")
        if "vibrometer" in self.roles:
            world.range_m_s_per_V = self._reading("vibrometer", self.instruments["vibrometer"].get_range(), "range")


class SimAcquisition(_SimInstrument):
    """Acquisition: one synchronized burst from the world (drive from the simulated chirp source).

    ``follow`` (a :class:`RealFollower`) brings the state of real instruments into the world before each
    burst, on a mixed rig.
    """

    role, label = "daq", "DAQ"

    def __init__(self, world: SimWorld, follow: Callable[[SimWorld], None] | None = None) -> None:
        super().__init__(world)
        self.follow = follow

    def channel_names(self) -> tuple[str, ...]:
        names = ("drive_monitor", "velocity")
        return ("drive_out", *names) if self.world.daq.loopback_channel else names

    def acquire(self, n_samples: int, fs_Hz: float, *, fire: Callable[[], None] | None = None,
                timeout_s: float = 10.0) -> BurstRecord:
        self._call("acquire", 0.0)
        duration = self.world.daq.overhead_s + n_samples / fs_Hz
        if duration > timeout_s:
            raise InstrumentError(f"a burst of {n_samples} samples at {fs_Hz:g} Hz takes {duration:.3g} s, longer "
                                  f"than timeout_s = {timeout_s:g} s", instrument="SIM DAQ")
        if self.follow is not None:
            self.follow(self.world)
        if fire is not None:
            fire()
        # after a finite burst the output is back at 0 V; the waveform stays loaded and armed, as on the NI
        return self.world.acquire(n_samples, fs_Hz)

    def loop_channel_names(self) -> tuple[str, ...]:
        return ("drive_monitor", "velocity")

    def run_loop(self, step: LoopStep, n_samples: int, fs_Hz: float, *, limits: LoopLimits,
                 timeout_s: float = 10.0, planned: np.ndarray | None = None) -> LoopRecord:
        """The simulated hardware-timed single-point loop (:meth:`SimWorld.run_loop`), in virtual time."""
        self._call("run_loop", 0.0)
        return self.world.run_loop(step, n_samples, fs_Hz, limits=limits, planned=planned)

    def read_state(self) -> dict[str, Any]:
        d = self.world.daq
        return self._state(channels=list(self.channel_names()), monitor_range_V=d.monitor_range_V,
                           velocity_range_V=d.velocity_range_V, bits=d.bits, filter_cutoff_Hz=d.filter.cutoff_Hz,
                           filter_order=d.filter.order, filter_kind=d.filter.kind, filter_enabled=d.filter.enabled,
                           bursts=self.world.burst_count, last_burst=dict(self.world.last_burst))
