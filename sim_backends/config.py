"""Settings of the simulated world and its instruments, as frozen dataclasses built from a rig file.

Defaults live here (one place); the rig-file schema in :mod:`labstand.sim.backends` declares keys without
defaults so that a key that is absent stays absent and the ``world`` sub-tables of several roles merge
without ambiguity.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from labstand.model import PatchDesign, StripDesign

_T = TypeVar("_T")


@dataclass(frozen=True)
class FaultScript:
    """Scripted faults of one role (all optional; counts are 1-based).

    Attributes
    ----------
    timeout_at_call : int or None
        The role raises InstrumentTimeout on its k-th counted call (see the role classes).
    stall_at_move : int or None
        Scan stage: the k-th ``move_to`` stops after ``stall_fraction`` of the travel.
    stall_fraction : float
        Part of the travel done before the stall, in [0, 1).
    overrange_at_move : int or None
        Vibrometer: while the spot sits where the k-th move put it, the output is driven into
        over-range (×``overrange_gain``) for ``overrange_bursts`` bursts.
    overrange_gain : float
        Factor on the vibrometer output during a forced over-range.
    overrange_bursts : int
        Bursts affected by the forced over-range (a re-measure after that is clean).
    dropout_at_burst : int or None
        Vibrometer: the k-th burst of the world has a laser dropout of ``dropout_burst_s``.
    dropout_burst_s : float
        Length of the scripted dropout, s.
    late_clock_at_sample : int or None
        DAQ: the k-th sample clock of closed loops (counted over every loop since the rig opened) is
        reported late, as a real single-point loop that missed its deadline (the watchdog stops it).
    """

    timeout_at_call: int | None = None
    stall_at_move: int | None = None
    stall_fraction: float = 0.5
    overrange_at_move: int | None = None
    overrange_gain: float = 100.0
    overrange_bursts: int = 1
    dropout_at_burst: int | None = None
    dropout_burst_s: float = 0.2
    late_clock_at_sample: int | None = None


@dataclass(frozen=True)
class WorldConfig:
    """The simulated strip's TRUE parameters, its tension history and the world's random seed.

    Attributes
    ----------
    seed : int
        Seed of the world's one ``numpy.random.Generator``.
    start_time_s : float
        Virtual clock at creation, s (``BurstRecord.t_start_s`` counts from here).
    laser_x_m : float
        Laser spot before any stage move, m (strip coordinate).
    tension_N, leading_edge_m, strip_kv_damping_Pa_s, patch_kv_damping_Pa_s, air_damping_Ns_m2,
    actuator_scale, patch_mass_scale, patch_stiffness_scale
        The true strip (see :class:`labstand.model.StripDesign` / ``PatchDesign``).
    n_elements : int
        Elements of the true FE model.
    n_modes : int or None
        Modes of the reduced model the time response uses (None: the model's default, 30).
    tension_rebuild_threshold_N : float
        The strip model is rebuilt only when the tension moved more than this since the last build, N.
    creep_N : float
        Total tension lost by creep of the Kapton: T(t) = T0 − creep_N·(1 − exp(−t/τ)), N.
    creep_time_constant_s : float
        τ of the creep, s (minutes for Kapton).
    tension_jump_N : float
        Scripted tension jump (a grip slipping), N; fires at ``tension_jump_at_s`` of virtual time or at
        the ``tension_jump_at_move``-th stage move, whichever comes first.
    tension_jump_duration_s : float or None
        How long the jump lasts, s (a grip that slips and re-seats, or a snag that lets go); None: for
        good.
    oversample : int
        Internal rate / DAQ rate. The strip and the 350 Hz filter run on the fine grid and the DAQ
        samples every ``oversample``-th point, so the filter removes the hold images before sampling as
        the analog one does (at ×1 the piecewise-linear hold would bias H1 by sinc² ≈ −0.7 dB at 320 Hz
        for 2048 Hz).
    """

    seed: int = 0
    start_time_s: float = 0.0
    laser_x_m: float = 0.1
    tension_N: float = 10.5
    leading_edge_m: float = 0.016
    strip_kv_damping_Pa_s: float = 4.0e3
    patch_kv_damping_Pa_s: float = 3.0e5
    air_damping_Ns_m2: float = 0.02
    actuator_scale: float = 1.0
    patch_mass_scale: float = 1.0
    patch_stiffness_scale: float = 1.0
    n_elements: int = 128
    n_modes: int | None = None
    tension_rebuild_threshold_N: float = 0.005
    creep_N: float = 0.0
    creep_time_constant_s: float = 600.0
    tension_jump_N: float = 0.0
    tension_jump_at_s: float | None = None
    tension_jump_at_move: int | None = None
    tension_jump_duration_s: float | None = None
    oversample: int = 4

    def design(self, tension_N: float | None = None) -> StripDesign:
        """The true :class:`StripDesign` (at ``tension_N`` if given)."""
        patch = PatchDesign(leading_edge_m=self.leading_edge_m, kv_damping_Pa_s=self.patch_kv_damping_Pa_s,
                            actuator_scale=self.actuator_scale, mass_scale=self.patch_mass_scale,
                            stiffness_scale=self.patch_stiffness_scale)
        return StripDesign(tension_N=self.tension_N if tension_N is None else tension_N,
                           air_damping_Ns_m2=self.air_damping_Ns_m2, kv_damping_Pa_s=self.strip_kv_damping_Pa_s,
                           patch=patch)


@dataclass(frozen=True)
class AmplifierConfig:
    """The simulated Trek: the same keys as the real one, plus its noise.

    ``output_limit_V`` is where the output physically clips; the safety budget also uses the bimorph
    rating. ``monitor_noise_V_per_rtHz`` is white noise at the monitor output, V/√Hz.
    ``allow_missing_limits`` comes from the rig's ``[rig]`` table: without it every budget limit is required.
    """

    gain: float = 50.0
    output_limit_V: float = 750.0
    input_limit_V: float | None = 15.0
    current_limit_A: float | None = 0.05
    capacitance_F: float | None = None
    rated_voltage_V: float | None = None
    monitor_ratio: float = 0.01
    monitor_tolerance: float = 0.05
    zero_tolerance_V: float = 1e-3
    monitor_noise_V_per_rtHz: float = 1e-7
    allow_missing_limits: bool = False
    faults: FaultScript = field(default_factory=FaultScript)


@dataclass(frozen=True)
class VibrometerConfig:
    """The simulated OFV-3001 channel.

    Attributes
    ----------
    ranges_mm_s_per_V : tuple of float
        Ranges the decoder offers, mm/s/V (OVD-01: 5, 25, 125, 1000).
    initial_range_mm_s_per_V : float
        Range at power-up, mm/s/V.
    full_scale_V : float
        Output swing, ±V; beyond it the output clips and the controller reports over-range.
    noise_density_m_s_per_rtHz : float
        Velocity noise floor, m/s/√Hz (white).
    dropout_rate_per_s : float
        Mean rate of random speckle dropouts during bursts, 1/s.
    dropout_duration_s : float
        Length of one random dropout, s.
    dropout_noise_V : float
        RMS of the garbage the demodulator outputs while the signal is lost, V.
    signal_level : float
        Optical signal level reported by ``signal_level()`` (0..1; lower after a dropout burst).
    """

    ranges_mm_s_per_V: tuple[float, ...] = (5.0, 25.0, 125.0, 1000.0)
    initial_range_mm_s_per_V: float = 5.0
    full_scale_V: float = 10.0
    noise_density_m_s_per_rtHz: float = 0.5e-6
    dropout_rate_per_s: float = 0.0
    dropout_duration_s: float = 0.005
    dropout_noise_V: float = 2.0
    signal_level: float = 0.8
    decoder: str = "OVD-01"
    low_pass: str = "350 Hz analog low-pass (simulated)"
    faults: FaultScript = field(default_factory=FaultScript)


@dataclass(frozen=True)
class LoadCellConfig:
    """The simulated load cell and meter.

    ``newtons_per_unit`` / ``zero_units`` are the meter calibration (as the real driver's); the meter
    shows ``zero_units + (T + offset_N + noise) / newtons_per_unit`` rounded to ``resolution_units``.
    """

    newtons_per_unit: float = 1.0
    zero_units: float = 0.0
    capacity_N: float | None = None
    offset_N: float = 0.0
    noise_N: float = 0.02
    resolution_units: float = 0.0
    read_time_s: float = 0.1
    faults: FaultScript = field(default_factory=FaultScript)


@dataclass(frozen=True)
class StageConfig:
    """The simulated linear stage (Zaber-like): strip coordinates, microsteps, trapezoidal moves."""

    x_min_m: float = 0.004
    x_max_m: float = 0.214
    microstep_m: float = 4.7625e-8
    x_at_zero_m: float = 0.0
    direction: int = 1
    speed_m_s: float = 0.02
    accel_m_s2: float = 0.2
    settle_s: float = 0.05
    move_timeout_s: float = 60.0
    faults: FaultScript = field(default_factory=FaultScript)


@dataclass(frozen=True)
class FilterConfig:
    """The analog low-pass (the paper's Ithaco, 350 Hz) on both analog DAQ inputs."""

    cutoff_Hz: float = 350.0
    order: int = 4
    kind: str = "butterworth"
    enabled: bool = True


@dataclass(frozen=True)
class DaqConfig:
    """The simulated DAQ: ranges, resolution, the filter ahead of it and its per-burst overhead."""

    monitor_range_V: float = 10.0
    velocity_range_V: float = 10.0
    ao_range_V: float = 10.0
    loopback_channel: str | None = None
    bits: int = 16
    overhead_s: float = 0.05
    filter: FilterConfig = field(default_factory=FilterConfig)
    faults: FaultScript = field(default_factory=FaultScript)


@dataclass(frozen=True)
class ChirpConfig:
    """The simulated chirp source (it plays on the DAQ clock, like the NI AO)."""

    max_amplitude_V: float = 1.0
    faults: FaultScript = field(default_factory=FaultScript)


def from_settings(cls: type[_T], settings: Mapping[str, Any], **extra: Any) -> _T:
    """Build ``cls`` from validated rig-table settings, ignoring keys it does not have."""
    names = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in settings.items():
        if key not in names:
            continue
        if key == "faults":
            value = from_settings(FaultScript, value)
        elif key == "filter":
            value = from_settings(FilterConfig, value)
        elif isinstance(value, (list, tuple)):
            value = tuple(value)
        kwargs[key] = value
    kwargs.update(extra)
    return cls(**kwargs)
