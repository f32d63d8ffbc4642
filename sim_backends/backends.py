"""The ``sim`` backend: entry-point factory and rig-file schema for every simulated role.

Register it with ``sim = "labstand.sim.backends:factory"`` in ``[project.entry-points."labstand.backends"]``.
Each role table accepts its own simulation keys, a ``faults`` sub-table and a ``world`` sub-table, and
also the keys of the real drivers in ``sessions/rigs/lab.toml`` (ignored unless the simulation uses
them: ranges, limits, calibration, microstep), so switching a role to the simulation is the one line
``backend = "sim"``. The ``world`` tables of all simulated roles merge into the one world; a key given
twice with different values is an error.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from labstand.errors import ConfigError
from labstand.rig.registry import BackendContext
from labstand.rig.schema import Field, TableSchema
from labstand.sim.config import (AmplifierConfig, ChirpConfig, DaqConfig, LoadCellConfig, StageConfig,
                                 VibrometerConfig, WorldConfig, from_settings)
from labstand.sim.filters import FILTER_KINDS
from labstand.rig.loader import RigConfig, actuator_capacitance_F
from labstand.rig.registry import is_simulated_backend
from labstand.sim.roles import (FOLLOWABLE_ROLES, RealFollower, SimAcquisition, SimAmplifier, SimChirpSource,
                                SimLoadCell, SimStage, SimVibrometer)
from labstand.sim.world import SimWorld

log = logging.getLogger(__name__)

#: Key of the world in ``BackendContext.shared``.
SHARED_KEY = "sim"

_ANY_TABLE = TableSchema({}, allow_extra=True)


def _f(kind: str, doc: str, **kw: Any) -> Field:
    return Field(kind, doc=doc, **kw)


# No defaults here: absent keys stay absent, defaults are the dataclasses' (labstand.sim.config).
WORLD_SCHEMA = TableSchema({
    "seed": _f("int", "seed of the world's random generator (0)", min=0),
    "start_time_s": _f("float", "virtual clock at start, s (0)"),
    "laser_x_m": _f("float", "laser spot before the first move, m (0.1)", min=0.0, max=1.0),
    "tension_N": _f("float", "TRUE initial tension, N (10.5)", min=0.1, max=100.0),
    "leading_edge_m": _f("float", "TRUE patch leading edge from the left grip, m (0.016)", min=0.0, max=0.18),
    "strip_kv_damping_Pa_s": _f("float", "TRUE Kelvin-Voigt beta of the strip, Pa s (4e3)", min=0.0, max=1e7),
    "patch_kv_damping_Pa_s": _f("float", "TRUE Kelvin-Voigt beta of the patch, Pa s (3e5)", min=0.0, max=1e9),
    "air_damping_Ns_m2": _f("float", "TRUE air damping gamma, N s/m^2 (0.02)", min=0.0, max=10.0),
    "actuator_scale": _f("float", "TRUE factor on the bimorph moment per volt over Table 1's (1; a PZT-5H "
                             "bimorph is about 1383)", min=0.0, max=1e4),
    "patch_mass_scale": _f("float", "TRUE factor on the patch mass (1)", min=0.01, max=100.0),
    "patch_stiffness_scale": _f("float", "TRUE factor on the patch bending stiffness (1)", min=0.01, max=100.0),
    "n_elements": _f("int", "elements of the true FE model (128)", min=8, max=1024),
    "n_modes": _f("int", "modes of the reduced time-response model (30)", min=2, max=200),
    "tension_rebuild_threshold_N": _f("float", "rebuild the model past this tension change, N (0.005)",
                                      min=0.0, max=10.0),
    "creep_N": _f("float", "tension lost by creep, N (0)", min=-10.0, max=10.0),
    "creep_time_constant_s": _f("float", "creep time constant, s (600)", min=1e-3, max=1e7),
    "tension_jump_N": _f("float", "scripted tension jump, N (0: none)", min=-50.0, max=50.0),
    "tension_jump_at_s": _f("float", "jump at this virtual time since start, s", min=0.0),
    "tension_jump_at_move": _f("int", "jump at this stage move (1-based)", min=1),
    "tension_jump_duration_s": _f("float", "the jump lasts this long, s (none: for good)", min=1e-3, max=1e7),
    "oversample": _f("int", "internal rate / DAQ rate (4)", min=1, max=64),
})

_TIMEOUT = {"timeout_at_call": _f("int", "raise InstrumentTimeout on this counted call (1-based)", min=1)}
FAULT_SCHEMAS: Mapping[str, TableSchema] = {
    "chirp_source": TableSchema(dict(_TIMEOUT)),
    "amplifier": TableSchema({}),
    "vibrometer": TableSchema({
        **_TIMEOUT,
        "overrange_at_move": _f("int", "force over-range at the spot of this move (1-based)", min=1),
        "overrange_gain": _f("float", "factor on the output while forced (100)", min=1.0, max=1e6),
        "overrange_bursts": _f("int", "bursts affected (1)", min=1, max=10_000),
        "dropout_at_burst": _f("int", "laser dropout in this burst (1-based)", min=1),
        "dropout_burst_s": _f("float", "length of that dropout, s (0.2)", min=1e-4, max=100.0),
    }),
    "load_cell": TableSchema(dict(_TIMEOUT)),
    "scan_stage": TableSchema({
        **_TIMEOUT,
        "stall_at_move": _f("int", "the stage stalls on this move_to (1-based)", min=1),
        "stall_fraction": _f("float", "part of the travel done before the stall (0.5)", min=0.0, max=0.999),
    }),
    "daq": TableSchema({
        **_TIMEOUT,
        "late_clock_at_sample": _f("int", "report this closed-loop sample clock late (1-based, over all loops)",
                                   min=1),
    }),
}

_CALIBRATION = TableSchema({
    "newtons_per_unit": _f("float", "N per displayed meter unit (1)", min=1e-9, max=1e9),
    "zero_units": _f("float", "reading taken as zero, meter units (0)"),
    "capacity_N": _f("float", "capacity, N (none)", min=0.0),
    "rated_output_mV_V": _f("float", "ignored by the simulation", min=0.0),
    "excitation_V": _f("float", "ignored by the simulation", min=0.0),
})
_FILTER = TableSchema({
    "cutoff_Hz": _f("float", "-3 dB frequency, Hz (350)", min=1.0, max=1e5),
    "order": _f("int", "filter order (4)", min=1, max=10),
    "kind": _f("str", "butterworth or bessel", choices=FILTER_KINDS),
    "enabled": _f("bool", "false: no filter (true)"),
})

# The real drivers' keys from sessions/rigs/lab.toml and tests/conformance: accepted so a role switches to
# the simulation by its backend line alone. Those the simulation does not use are documented as ignored.
_IGNORED = "real-driver key, ignored by the simulation"
_ROLE_FIELDS: Mapping[str, dict[str, Field]] = {
    "chirp_source": {
        "max_amplitude_V": _f("float", "source peak limit, V (1)", min=0.001, max=10.0),
        "device": _f("str", _IGNORED), "resource": _f("str", _IGNORED), "visa_library": _f("str", _IGNORED),
        "channel": _f("int", _IGNORED), "arb_name": _f("str", _IGNORED), "max_points": _f("int", _IGNORED),
        "timeout_s": _f("float", _IGNORED),
    },
    "amplifier": {
        "gain": _f("float", "V/V (50)", min=0.1, max=1000.0),
        "output_limit_V": _f("float", "output limit where the output clips, V (750)", min=1.0, max=750.0),
        "input_limit_V": _f("float", "input limit, V (15)", min=0.01, max=15.0),
        "current_limit_A": _f("float", "output current limit, A (0.05)", min=1e-6, max=0.2),
        "capacitance_F": _f("float", "actuator capacitance, F; the larger of this and [bimorph] applies", min=0.0,
                            max=1e-3, min_exclusive=True),
        "monitor_ratio": _f("float", "monitor V per output V (0.01)", min=1e-4, max=1.0),
        "monitor_tolerance": _f("float", "relative RMS (0.05)", min=1e-4, max=1.0),
        "zero_tolerance_V": _f("float", "start/end tolerance, V (1e-3)", min=0.0, max=0.1),
        "monitor_noise_V_per_rtHz": _f("float", "monitor noise density, V/sqrt(Hz) (1e-7)", min=0.0, max=1.0),
    },
    "vibrometer": {
        "ranges_mm_s_per_V": _f("float_list", "ranges, mm/s/V ([5, 25, 125, 1000])", min=1e-3, max=1e5),
        "initial_range_mm_s_per_V": _f("float", "range at power-up, mm/s/V (5)", min=1e-3, max=1e5),
        "full_scale_V": _f("float", "output swing, +-V (10)", min=0.1, max=100.0),
        "noise_density_m_s_per_rtHz": _f("float", "velocity noise floor, m/s/sqrt(Hz) (5e-7)", min=0.0, max=1.0),
        "dropout_rate_per_s": _f("float", "random speckle dropouts per second of burst (0)", min=0.0, max=1e3),
        "dropout_duration_s": _f("float", "length of one random dropout, s (0.005)", min=1e-5, max=10.0),
        "dropout_noise_V": _f("float", "RMS garbage during a dropout, V (2)", min=0.0, max=100.0),
        "signal_level": _f("float", "reported optical level, 0..1 (0.8)", min=0.0, max=1.0),
        "decoder": _f("str", "decoder name for identify/read_state (OVD-01)"),
        "low_pass": _f("str", "low-pass description for the metadata"),
        "serial": _f("table", _IGNORED, schema=_ANY_TABLE), "decoder_index": _f("int", _IGNORED),
        "list_separators": _f("str", _IGNORED), "error_prefix": _f("str", _IGNORED),
    },
    "load_cell": {
        "calibration": _f("table", "meter calibration (as the real meter's)", schema=_CALIBRATION),
        "offset_N": _f("float", "reading offset before tare, N (0)", min=-1e4, max=1e4),
        "noise_N": _f("float", "RMS reading noise, N (0.02)", min=0.0, max=1e3),
        "resolution_units": _f("float", "display resolution, meter units (0: none)", min=0.0),
        "read_time_s": _f("float", "virtual time of one reading, s (0.1)", min=0.0, max=60.0),
        "serial": _f("table", _IGNORED, schema=_ANY_TABLE), "recognition": _f("str", _IGNORED),
        "address": _f("int", _IGNORED), "overload_letters": _f("str", _IGNORED), "command_mode": _f("bool", _IGNORED),
    },
    "scan_stage": {
        "x_min_m": _f("float", "lowest strip x, m (0.004)", min=-1.0, max=1.0),
        "x_max_m": _f("float", "highest strip x, m (0.214)", min=-1.0, max=1.0),
        "microstep_m": _f("float", "position resolution, m (4.7625e-8)", min=1e-12, max=1e-3),
        "x_at_zero_m": _f("float", "strip x of the home position, m (0)", min=-1.0, max=1.0),
        "direction": _f("int", "+1 or -1 (1)", choices=(1, -1)),
        "speed_m_s": _f("float", "top speed, m/s (0.02)", min=1e-6, max=10.0),
        "accel_m_s2": _f("float", "acceleration, m/s^2 (0.2)", min=1e-6, max=100.0),
        "settle_s": _f("float", "stage settling after a move, s (0.05)", min=0.0, max=60.0),
        "move_timeout_s": _f("float", "longest move, s (60)", min=0.1, max=3600.0),
        "serial": _f("table", _IGNORED, schema=_ANY_TABLE), "device": _f("int", _IGNORED),
        "axis": _f("int", _IGNORED), "use_checksum": _f("bool", _IGNORED), "use_message_ids": _f("bool", _IGNORED),
        "again_retries": _f("int", _IGNORED), "poll_interval_s": _f("float", _IGNORED),
    },
    "daq": {
        "monitor_range_V": _f("float", "monitor input range, +-V (10)", min=0.1, max=10.0),
        "velocity_range_V": _f("float", "velocity input range, +-V (10)", min=0.1, max=10.0),
        "ao_range_V": _f("float", "AO / loop-back range, +-V (10)", min=0.1, max=10.0),
        "loopback_channel": _f("str", "if set, a drive_out channel is recorded"),
        "bits": _f("int", "ADC resolution (16)", min=8, max=24),
        "overhead_s": _f("float", "task setup per burst, s (0.05)", min=0.0, max=10.0),
        "filter": _f("table", "the analog low-pass on both inputs", schema=_FILTER),
        "follow_real": _f("str_list", "real roles whose state the simulated burst takes (mixed rig): the real "
                                      "stage's position, the real vibrometer's range", choices=FOLLOWABLE_ROLES),
        "device": _f("str", _IGNORED), "monitor_channel": _f("str", _IGNORED),
        "velocity_channel": _f("str", _IGNORED), "ao_channel": _f("str", _IGNORED),
        "start_trigger": _f("str", _IGNORED),
    },
}


def _stage_check(values: dict[str, Any], file: str, prefix: str) -> None:
    lo = values.get("x_min_m", StageConfig.x_min_m)
    hi = values.get("x_max_m", StageConfig.x_max_m)
    if not lo < hi:
        raise ConfigError(f"must be greater than {prefix}.x_min_m = {lo!r}", file=file, key=f"{prefix}.x_max_m",
                          value=hi, allowed=f"> {lo!r}")


SCHEMA: Mapping[str, TableSchema] = {
    role: TableSchema({**fields, "faults": _f("table", "scripted faults", schema=FAULT_SCHEMAS[role]),
                       "world": _f("table", "the shared simulated world", schema=WORLD_SCHEMA)},
                      check=_stage_check if role == "scan_stage" else None)
    for role, fields in _ROLE_FIELDS.items()
}

_CLASSES = {"chirp_source": SimChirpSource, "amplifier": SimAmplifier, "vibrometer": SimVibrometer,
            "load_cell": SimLoadCell, "scan_stage": SimStage, "daq": SimAcquisition}


def _merge_world(context: BackendContext) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    source: dict[str, str] = {}
    file = str(context.rig_path or "<rig>")
    for role, rc in context.rig.roles.items():
        if not getattr(rc.factory, "is_labstand_sim", False):
            continue
        for key, value in (rc.settings.get("world") or {}).items():
            if key in merged and merged[key] != value:
                raise ConfigError(f"differs from {source[key]}.world.{key} = {merged[key]!r}; the simulated "
                                  "roles share one world", file=file, key=f"{role}.world.{key}", value=value,
                                  allowed=repr(merged[key]))
            merged[key] = value
            source[key] = role
    return merged


def build_world(context: BackendContext) -> SimWorld:
    """The world described by every simulated role of the rig in ``context`` (not stored anywhere)."""
    settings = {role: rc.settings for role, rc in context.rig.roles.items()
                if getattr(rc.factory, "is_labstand_sim", False)}
    bimorph = context.rig.bimorph or {}

    def part(role: str, cls: type, **extra: Any) -> Any:
        return from_settings(cls, settings.get(role, {}), **extra)

    amplifier = part("amplifier", AmplifierConfig, rated_voltage_V=bimorph.get("rated_voltage_V"),
                     capacitance_F=actuator_capacitance_F(settings.get("amplifier", {}), bimorph),
                     allow_missing_limits=bool(context.rig.rig.get("allow_missing_limits", False)))
    calibration = dict(settings.get("load_cell", {}).get("calibration") or {})
    load_cell = part("load_cell", LoadCellConfig, **{k: calibration[k] for k in
                                                     ("newtons_per_unit", "zero_units", "capacity_N")
                                                     if k in calibration})
    world = SimWorld(from_settings(WorldConfig, _merge_world(context)), amplifier=amplifier,
                     vibrometer=part("vibrometer", VibrometerConfig), load_cell=load_cell,
                     stage=part("scan_stage", StageConfig), daq=part("daq", DaqConfig),
                     chirp=part("chirp_source", ChirpConfig))
    return world


def check_rig(config: RigConfig, file: str) -> None:
    """A simulated DAQ beside a real stage or vibrometer must follow them (``[daq] follow_real``), or the
    simulated velocity would silently ignore where the real stage is and which range the real vibrometer
    is on; and it may follow only roles that are real."""
    daq = config.roles.get("daq")
    if daq is None or not getattr(daq.factory, "is_labstand_sim", False):
        return
    follow = tuple(daq.settings.get("follow_real") or ())
    real = [r for r in FOLLOWABLE_ROLES if r in config.roles and not is_simulated_backend(config.roles[r].factory)]
    for role in real:
        if role not in follow:
            raise ConfigError(f"the simulated DAQ would ignore the real {role} ([{role}] backend "
                              f"'{config.roles[role].backend}'): say that it follows it, or simulate that role "
                              f"too", file=file, key="daq.follow_real", value=list(follow) or None,
                              allowed=repr([*follow, role]))
    for role in follow:
        if role not in real:
            raise ConfigError(f"[{role}] is not a real instrument of this rig, so there is nothing to follow",
                              file=file, key="daq.follow_real", value=list(follow),
                              allowed=repr(real) if real else "leave follow_real out")


def world_of(context_or_rig: Any) -> SimWorld:
    """The world of an opened rig (``Rig``) or of a ``BackendContext``; KeyError if it has none."""
    context = getattr(context_or_rig, "context", context_or_rig)
    return context.shared[SHARED_KEY]


def factory(role: str, config: Mapping[str, Any], context: BackendContext) -> Any:
    """Entry-point factory: the simulated instrument for ``role`` on the rig's one shared world."""
    if role not in _CLASSES:
        raise ConfigError(f"the sim backend does not provide role '{role}'", key=role,
                          allowed=", ".join(sorted(_CLASSES)))
    world = context.shared.get(SHARED_KEY)
    if world is None:
        world = build_world(context)
        context.shared[SHARED_KEY] = world
        log.info("simulated world created (seed %d, true tension %.4g N)", world.seed, world.config.tension_N)
    if role == "daq" and config.get("follow_real"):
        return SimAcquisition(world, follow=RealFollower(context.instruments, config["follow_real"]))
    return _CLASSES[role](world)


factory.schema = SCHEMA  # type: ignore[attr-defined]
factory.is_labstand_sim = True  # type: ignore[attr-defined]
factory.offline_roles = tuple(_CLASSES)  # type: ignore[attr-defined]  # a simulated instrument opens nothing
factory.simulated = True  # type: ignore[attr-defined]
factory.check_rig = check_rig  # type: ignore[attr-defined]
