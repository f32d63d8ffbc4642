"""The ``[control]`` table of a session file: a closed-loop session's controller and tests, as data.

Keys (everything optional except ``sensor_x_m``)::

    [control]
    sensor_x_m = 0.1142          # the vibrometer point the controller's estimator uses; the laser stays there
    fs_Hz = 2000.0               # the loop's sample clock (DAQ rate), > 2 x the anti-alias cutoff
    design_modes = 3             # modes of the design model
    q1 = 100.0                   # LQR weights (the paper's Eq. 29: 100, 1, 0.01); r on PZT volts^2
    q2 = 1.0
    r = 0.01
    process_noise = 1e-8         # Kalman: modal force intensity W [kg m^2/s^3] ...
    measurement_noise = 1e-12    # ... and velocity noise intensity V [(m/s)^2/Hz]
    actuator_scale = 1.0         # the DESIGN model's bimorph moment per volt over Table 1's (the rig's is what it is)
    design_elements = 64         # elements of the design model (its full-order model is the check)
    controller = ["off", "on"]   # each excitation is run with the controller off, then on
    max_command_V = 1.0          # watchdog limit at the amplifier input (default: what the voltage budget allows;
                                 # never more)
    max_late_samples = 0         # late sample clocks tolerated before the watchdog stops the loop
    vibrometer_range_mm_s_per_V = 1000.0   # fixed range for the loop (default: the finest that holds the
                                           # model's predicted peak twice over)
    search_alternatives = true   # if the design is unstable with the chain, run the best stable alternative

    [control.ring_down]          # excite, then let the strip ring down with the controller off or on
    modes = [1, 2, 3]            # a sine burst at each mode's model frequency (default: every design mode)
    cycles = 20
    amplitude_V = 0.1            # burst peak at the amplifier input
    initial_condition = false    # also the paper's w(0) = sin(3 pi x/L)/256, v(0) = 0 (simulated rig only)
    record_s = 1.0               # record after the excitation
    settle_s = 2.0               # rig time between tests (the previous ring-down dies out)

    [control.frf]                # closed-loop FRFs at the sensor point: the [excitation] chirp added to the
    enabled = false              # controller's command, H against the chirp
    averages = 4
    record_s = 2.0
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from labstand.control.lqg import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE
from labstand.control.lqr import PAPER_Q1, PAPER_Q2, PAPER_R
from labstand.errors import ConfigError
from labstand.scan.plan import STRIP_LENGTH_M

CONTROLLER_STATES: tuple[str, ...] = ("off", "on")


def _positive(value: float, key: str, allowed: str = "> 0") -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError("must be a positive number", key=key, value=value, allowed=allowed)


def _integer(value: Any, key: str, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError("must be an integer in range", key=key, value=value, allowed=f"{lo} .. {hi}")


@dataclass(frozen=True)
class RingDownTests:
    """Ring-down tests: each excitation played with the loop open, then the free decay recorded."""

    modes: tuple[int, ...] | None = None
    cycles: int = 20
    amplitude_V: float = 0.1
    initial_condition: bool = False
    record_s: float = 1.0
    settle_s: float = 2.0

    def __post_init__(self) -> None:
        if self.modes is not None:
            modes = tuple(self.modes)
            for m in modes:
                _integer(m, "control.ring_down.modes", 1, 50)
            if len(set(modes)) != len(modes):
                raise ConfigError("modes must be distinct", key="control.ring_down.modes", value=list(modes),
                                  allowed="distinct mode numbers, 1-based")
            object.__setattr__(self, "modes", modes)
        _integer(self.cycles, "control.ring_down.cycles", 1, 10_000)
        _positive(self.amplitude_V, "control.ring_down.amplitude_V", "> 0 V (the voltage budget caps it)")
        _positive(self.record_s, "control.ring_down.record_s", "0 < record_s <= 60 s")
        if self.record_s > 60:
            raise ConfigError("record too long", key="control.ring_down.record_s", value=self.record_s,
                              allowed="0 < record_s <= 60 s")
        if not (math.isfinite(self.settle_s) and 0 <= self.settle_s <= 600):
            raise ConfigError("settle time out of range", key="control.ring_down.settle_s", value=self.settle_s,
                              allowed="0 .. 600 s")


@dataclass(frozen=True)
class FrfTests:
    """Closed-loop FRFs at the sensor point: the session's chirp added to the command, H against it."""

    enabled: bool = False
    averages: int = 4
    record_s: float = 2.0

    def __post_init__(self) -> None:
        _integer(self.averages, "control.frf.averages", 1, 1000)
        _positive(self.record_s, "control.frf.record_s", "0 < record_s <= 60 s")
        if self.record_s > 60:
            raise ConfigError("record too long", key="control.frf.record_s", value=self.record_s,
                              allowed="0 < record_s <= 60 s")


@dataclass(frozen=True)
class LoopTest:
    """One closed-loop test of a session, in running order.

    kind : 'ring_down' or 'frf'
    excitation : 'burst' (a sine burst at ``mode``), 'initial' (the paper's w(0)) or 'chirp'
    controller_on : whether the controller acts (after the excitation, for a ring-down)
    """

    index: int
    kind: str
    excitation: str
    mode: int | None
    controller_on: bool

    @property
    def label(self) -> str:
        what = {"burst": f"burst at mode {self.mode}", "initial": "paper's w(0)", "chirp": "chirp"}[self.excitation]
        return f"{self.kind.replace('_', '-')} {what}, controller {'on' if self.controller_on else 'off'}"

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "kind": self.kind, "excitation": self.excitation, "mode": self.mode,
                "controller_on": self.controller_on, "label": self.label}


@dataclass(frozen=True)
class ControlPlan:
    """Everything a closed-loop session designs and runs (see the module docstring for the keys)."""

    sensor_x_m: float
    fs_Hz: float = 2000.0
    design_modes: int = 3
    q1: float = PAPER_Q1
    q2: float = PAPER_Q2
    r: float = PAPER_R
    process_noise: float = DEFAULT_PROCESS_NOISE
    measurement_noise: float = DEFAULT_MEASUREMENT_NOISE
    actuator_scale: float = 1.0
    design_elements: int = 64
    controller: tuple[str, ...] = CONTROLLER_STATES
    max_command_V: float | None = None
    max_late_samples: int = 0
    vibrometer_range_mm_s_per_V: float | None = None
    search_alternatives: bool = True
    ring_down: RingDownTests = field(default_factory=RingDownTests)
    frf: FrfTests = field(default_factory=FrfTests)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sensor_x_m) and 0 < self.sensor_x_m < STRIP_LENGTH_M):
            raise ConfigError("sensor must lie on the strip, between the grips", key="control.sensor_x_m",
                              value=self.sensor_x_m, allowed=f"0 < x < {STRIP_LENGTH_M} m")
        if not (math.isfinite(self.fs_Hz) and 100 <= self.fs_Hz <= 20_000):
            raise ConfigError("loop rate out of range", key="control.fs_Hz", value=self.fs_Hz,
                              allowed="100 .. 20000 Hz (a single-point loop in Python)")
        _integer(self.design_modes, "control.design_modes", 1, 20)
        for name in ("q1", "q2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError("LQR state weight must be finite and non-negative", key=f"control.{name}",
                                  value=value, allowed=">= 0")
        for name in ("r", "process_noise", "measurement_noise", "actuator_scale"):
            _positive(getattr(self, name), f"control.{name}")
        _integer(self.design_elements, "control.design_elements", 16, 256)
        states = tuple(self.controller)
        if not states or any(s not in CONTROLLER_STATES for s in states) or len(set(states)) != len(states):
            raise ConfigError("controller must list 'off' and/or 'on', each once", key="control.controller",
                              value=list(states), allowed='["off", "on"], ["on"] or ["off"]')
        object.__setattr__(self, "controller", states)
        if self.max_command_V is not None:
            _positive(self.max_command_V, "control.max_command_V",
                      "> 0 V, within the voltage budget (leave it out for the budget's own limit)")
        _integer(self.max_late_samples, "control.max_late_samples", 0, 1_000_000)
        if self.vibrometer_range_mm_s_per_V is not None:
            _positive(self.vibrometer_range_mm_s_per_V, "control.vibrometer_range_mm_s_per_V",
                      "one of the vibrometer's ranges [mm/s/V]")
        modes = self.burst_modes
        if any(m > self.design_modes for m in modes):
            raise ConfigError("ring-down bursts must excite design modes (their damping is what is compared)",
                              key="control.ring_down.modes", value=list(modes),
                              allowed=f"mode numbers 1 .. design_modes = {self.design_modes}")
        if not self.tests():
            raise ConfigError("the [control] table asks for no test", key="control.ring_down.modes", value=[],
                              allowed="at least one burst mode, initial_condition = true, or [control.frf] enabled")

    @property
    def burst_modes(self) -> tuple[int, ...]:
        modes = self.ring_down.modes
        return tuple(range(1, self.design_modes + 1)) if modes is None else tuple(modes)

    def tests(self) -> tuple[LoopTest, ...]:
        """Every test in running order: ring-downs (initial condition first, then each burst mode), then
        FRFs; each with the controller off and on as ``controller`` lists."""
        out: list[LoopTest] = []
        ons = [s == "on" for s in self.controller]
        excitations: list[tuple[str, int | None]] = []
        if self.ring_down.initial_condition:
            excitations.append(("initial", None))
        excitations += [("burst", m) for m in self.burst_modes]
        for excitation, mode in excitations:
            for on in ons:
                out.append(LoopTest(len(out), "ring_down", excitation, mode, on))
        if self.frf.enabled:
            for on in ons:
                out.append(LoopTest(len(out), "frf", "chirp", None, on))
        return tuple(out)

    def describe(self) -> str:
        """What the session will do, for ``labstand run --plan``."""
        limit = "the voltage budget's" if self.max_command_V is None else f"{self.max_command_V:g} V"
        lines = [f"closed-loop plan: LQG on {self.design_modes} modes (q1={self.q1:g} q2={self.q2:g} r={self.r:g}, "
                 f"W={self.process_noise:g} V={self.measurement_noise:g}), sensor at {1e3 * self.sensor_x_m:.1f} mm, "
                 f"loop at {self.fs_Hz:g} Hz",
                 f"  design model: actuator {self.actuator_scale:g} x Table 1, {self.design_elements} elements; "
                 f"checked on its full-order model with the rig's chain",
                 f"  watchdog: command limit {limit} at the amplifier input, {self.max_late_samples} late clock(s) "
                 f"tolerated"]
        for t in self.tests():
            lines.append(f"  test {t.index}: {t.label}")
        rd = self.ring_down
        lines.append(f"  ring-downs: {rd.cycles}-cycle bursts of {rd.amplitude_V:g} V, {rd.record_s:g} s records, "
                     f"{rd.settle_s:g} s between tests")
        if self.frf.enabled:
            lines.append(f"  FRFs: {self.frf.averages} x {self.frf.record_s:g} s chirps ([excitation]) at the sensor")
        return "\n".join(lines)

    def as_table(self) -> dict[str, Any]:
        """The ``[control]`` table that builds this plan (for the archive and ``--resume``)."""
        table = {k: v for k, v in asdict(self).items() if k not in ("ring_down", "frf") and v is not None}
        table["controller"] = list(self.controller)
        ring = {k: v for k, v in asdict(self.ring_down).items() if v is not None}
        if "modes" in ring:
            ring["modes"] = list(ring["modes"])
        table["ring_down"] = ring
        table["frf"] = asdict(self.frf)
        return table
