"""Session files: a TOML description of a scan, validated into a :class:`Session` holding a ScanPlan.

Keys (every table optional except ``[session].rig``; defaults are the ScanPlan defaults)::

    [session]
    name = "dry run"                 # label (default: the file name without .toml)
    description = "..."
    rig = "rigs/sim.toml"            # rig file, relative to this session file
    seed = 20250301                  # seed of the session's random generator (simulated noise)
    output_dir = "runs"              # where `labstand run` puts the archive without --out
                                     # (relative to the current directory); archive = <output_dir>/<name>_<UTC time>

    [points]                         # either count (+ length_m) or an explicit x_m list
    count = 20                       # x_i = length_m * (i + 1) / (count + 1)
    length_m = 0.218
    x_m = [0.02, 0.05, ...]          # explicit positions from the left grip [m]

    [tension]
    nominal_N = 10.5                 # one value or a list: one archive block per tension
    settle_s = 10.0                  # wait after setting a tension
    tolerance_N = 0.3                # gate: |reading - nominal|
    max_drift_N = 0.2                # gate: |after - before| within an attempt
    max_departure_N = 0.1            # gate: |point tension - running median of the block's last 5 points|;
                                     # a point still beyond it after re-measuring is kept and flagged

    [excitation]                     # labstand.signals.ChirpSpec
    f_start_Hz = 0.1
    f_stop_Hz = 325.0
    amplitude_V = 0.5                # at the amplifier input
    sweep = "linear"                 # or "log"
    burst_fraction = 0.5
    taper_s = 0.01

    [acquisition]
    fs_Hz = 2048.0
    record_s = 4.0
    averages = 10
    settle_s = 0.5
    window = "rectangular"
    timeout_margin_s = 5.0

    [quality]
    band_Hz = [50.0, 320.0]          # modes 1-3
    min_coherence = 0.7
    coherence_quantile = 0.2         # 80 % of the lines must pass; 0: the minimum over the band
    max_retries = 2
    check_monitor = true             # monitor vs gain x input through the rig's [conditioning]

    [scan]
    home_stage = true

    [control]                        # a closed-loop session instead of a scan (labstand.scan.control_plan)
    sensor_x_m = 0.1142              # the points are then the sensor point alone: no [points] table
    ...

The file is read as UTF-8. Path values are checked before the file system sees them (no NUL, no name
longer than 255 bytes; ``output_dir`` must be creatable), every number must be finite, and the plan's
size is bounded before anything is allocated (:data:`labstand.scan.plan.MAX_POINTS`, ``MAX_TENSION_BLOCKS``,
``MAX_RECORD_SAMPLES``, ``MAX_POINT_MEMORY_BYTES``).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from labstand.errors import ConfigError
from labstand.rig.loader import read_toml
from labstand.scan.control_plan import ControlPlan, FrfTests, RingDownTests
from labstand.scan.plan import (MAX_POINTS, STRIP_LENGTH_M, AcquisitionSettings, QualityGate, ScanPlan,
                                config_message, equally_spaced_points)
from labstand.signals.chirp import ChirpSpec

log = logging.getLogger(__name__)

_NUMBER = "a number"
#: Longest path a session file may give (rig, output_dir), characters; longest single name, bytes.
MAX_PATH_LENGTH = 4096
MAX_NAME_BYTES = 255
#: Longest session name (it becomes part of the archive folder's name).
MAX_NAME_LENGTH = 200
#: Longest list a session file may give (points.x_m, tension.nominal_N); the plan bounds each further.
MAX_LIST_LENGTH = MAX_POINTS


@dataclass(frozen=True)
class _Key:
    kind: str  # "float", "int", "bool", "str", "float_list", "float_or_list", "int_list", "str_list", "table"
    allowed: str = ""
    table: dict[str, "_Key"] | None = None  # the keys of a sub-table


SCHEMA: dict[str, dict[str, _Key]] = {
    "session": {"name": _Key("str"), "description": _Key("str"), "rig": _Key("str", "a rig file path"),
                "seed": _Key("int", "an integer >= 0"), "output_dir": _Key("str", "a directory path")},
    "points": {"count": _Key("int", "an integer >= 1"), "length_m": _Key("float", "> 0 m"),
               "x_m": _Key("float_list", "a list of positions in m")},
    "tension": {"nominal_N": _Key("float_or_list", "a tension in N or a list of them"),
                "settle_s": _Key("float", "0 .. 3600 s"), "tolerance_N": _Key("float", "> 0 N"),
                "max_drift_N": _Key("float", "> 0 N"), "max_departure_N": _Key("float", "> 0 N")},
    "excitation": {"f_start_Hz": _Key("float"), "f_stop_Hz": _Key("float"), "amplitude_V": _Key("float"),
                   "sweep": _Key("str", "'linear' or 'log'"), "burst_fraction": _Key("float"),
                   "taper_s": _Key("float")},
    "acquisition": {"fs_Hz": _Key("float"), "record_s": _Key("float"), "averages": _Key("int"),
                    "settle_s": _Key("float"), "window": _Key("str"), "timeout_margin_s": _Key("float")},
    "quality": {"band_Hz": _Key("float_list", "[low, high] in Hz"), "min_coherence": _Key("float", "0 .. 1"),
                "max_retries": _Key("int", "0 .. 20"), "check_monitor": _Key("bool"),
                "coherence_quantile": _Key("float", "0 <= q < 1")},
    "scan": {"home_stage": _Key("bool")},
    "control": {
        "sensor_x_m": _Key("float", "a position on the strip in m"), "fs_Hz": _Key("float"),
        "design_modes": _Key("int"), "q1": _Key("float"), "q2": _Key("float"), "r": _Key("float"),
        "process_noise": _Key("float"), "measurement_noise": _Key("float"), "actuator_scale": _Key("float"),
        "design_elements": _Key("int"), "controller": _Key("str_list", 'a list of "off" and/or "on"'),
        "max_command_V": _Key("float"), "max_late_samples": _Key("int"),
        "vibrometer_range_mm_s_per_V": _Key("float"), "search_alternatives": _Key("bool"),
        "ring_down": _Key("table", "[control.ring_down]", table={
            "modes": _Key("int_list", "a list of mode numbers (1-based)", ), "cycles": _Key("int"),
            "amplitude_V": _Key("float"), "initial_condition": _Key("bool"), "record_s": _Key("float"),
            "settle_s": _Key("float")}),
        "frf": _Key("table", "[control.frf]", table={
            "enabled": _Key("bool"), "averages": _Key("int"), "record_s": _Key("float")}),
    },
}


@dataclass(frozen=True)
class Session:
    """A validated session: what to do (the plan) and with which rig.

    Attributes
    ----------
    name : str
    description : str
    path : Path or None
        The session file (None when built in Python).
    rig_path : Path
        The rig file, absolute.
    seed : int or None
        Seed of the session's random generator (the simulated world's noise).
    output_dir : Path
        Default parent directory of the archive.
    plan : ScanPlan
    config : dict
        The resolved session as plain data (what the archive stores and ``--resume`` rebuilds from).
    control : ControlPlan or None
        A closed-loop session's controller and tests (the ``[control]`` table); None for a scan.
    """

    name: str
    description: str
    path: Path | None
    rig_path: Path
    seed: int | None
    output_dir: Path
    plan: ScanPlan
    config: dict[str, Any]
    control: ControlPlan | None = None


def _check_value(file: str, table: str, key: str, spec: _Key, value: Any) -> Any:
    full = f"{table}.{key}"

    def bad(msg: str) -> ConfigError:
        return ConfigError(msg, file=file, key=full, value=value, allowed=spec.allowed or spec.kind)

    if spec.kind == "str":
        if not isinstance(value, str):
            raise bad("must be a string")
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("must be an integer")
        return value
    if spec.kind == "float":
        return _finite(value, file, full, spec.allowed)
    if spec.kind == "table":
        if not isinstance(value, Mapping):
            raise bad("must be a table")
        return _checked_table(file, full, spec.table or {}, value)
    if spec.kind in ("int_list", "str_list"):
        want, what = (int, "integers") if spec.kind == "int_list" else (str, "strings")
        if not isinstance(value, list):
            raise bad(f"must be a list of {what}")
        if len(value) > MAX_LIST_LENGTH:
            raise bad(f"has {len(value)} values, more than any plan allows ({MAX_LIST_LENGTH})")
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, want):
                raise ConfigError(f"must be one of a list of {what}", file=file, key=f"{full}[{i}]", value=v,
                                  allowed=spec.allowed)
        return list(value)
    if spec.kind in ("float_list", "float_or_list"):
        if spec.kind == "float_or_list" and isinstance(value, (int, float)) and not isinstance(value, bool):
            return [_finite(value, file, full, spec.allowed)]
        if not isinstance(value, list) or not value:
            raise bad("must be a non-empty list of numbers")
        if len(value) > MAX_LIST_LENGTH:
            raise bad(f"has {len(value)} values, more than any plan allows ({MAX_LIST_LENGTH})")
        return [_finite(v, file, f"{full}[{i}]", spec.allowed) for i, v in enumerate(value)]
    raise AssertionError(spec.kind)  # pragma: no cover - schema typo


def _checked_table(file: str, table: str, keys: Mapping[str, _Key], content: Mapping[str, Any]) -> dict[str, Any]:
    checked: dict[str, Any] = {}
    for key, value in content.items():
        if key not in keys:
            raise ConfigError("unknown key", file=file, key=f"{table}.{key}", value=value,
                              allowed=", ".join(sorted(keys)))
        checked[key] = _check_value(file, table, key, keys[key], value)
    return checked


def _finite(value: Any, file: str, key: str, allowed: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"must be {_NUMBER}", file=file, key=key, value=value, allowed=allowed or _NUMBER)
    try:
        number = float(value)
    except OverflowError:  # an integer with hundreds of digits
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError("must be a finite number (not NaN or inf)", file=file, key=key, value=value,
                          allowed=allowed or _NUMBER)
    return number


def _path_value(value: str, file: str, key: str, allowed: str) -> Path:
    """A path written in a session file, checked before the file system sees it: no NUL, no name longer
    than a file system takes, not absurdly long."""
    if not value.strip() or "\0" in value or len(value) > MAX_PATH_LENGTH:
        raise ConfigError("not a usable path", file=file, key=key, value=value,
                          allowed=f"{allowed}: no NUL characters, at most {MAX_PATH_LENGTH} characters")
    too_long = [part for part in Path(value).parts if len(os.fsencode(part)) > MAX_NAME_BYTES]
    if too_long:
        raise ConfigError(f"a folder or file name is longer than {MAX_NAME_BYTES} bytes", file=file, key=key,
                          value=value, allowed=f"{allowed} with names of at most {MAX_NAME_BYTES} bytes")
    return Path(value)


def _check_output_dir(path: Path, file: str, key: str) -> None:
    """The archive's parent folder must exist or be creatable: its nearest existing ancestor is a writable
    folder (so an archive path that cannot be made is refused now, not after the rig was opened)."""
    probe = path.absolute()
    try:
        while not probe.exists():
            if probe.parent == probe:
                break
            probe = probe.parent
        if not probe.is_dir():
            raise ConfigError(f"cannot hold archives: {probe} is a file, not a folder", file=file, key=key,
                              value=str(path), allowed="a folder, or a path that can be created")
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"cannot hold archives: {probe} is not writable", file=file, key=key,
                              value=str(path), allowed="a folder you can write to")
    except OSError as exc:
        raise ConfigError(f"cannot be used: {exc.strerror or exc}", file=file, key=key, value=str(path),
                          allowed="a folder path") from None


def _validated_tables(data: Mapping[str, Any], file: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for table, content in data.items():
        if table not in SCHEMA:
            raise ConfigError("unknown table", file=file, key=table, allowed=", ".join(f"[{t}]" for t in SCHEMA))
        if not isinstance(content, Mapping):
            raise ConfigError("must be a table", file=file, key=table, value=content, allowed=f"[{table}]")
        out[table] = _checked_table(file, table, SCHEMA[table], content)
    return out


def _control_plan(values: Mapping[str, Any], file: str) -> ControlPlan:
    """The [control] table (already type-checked) as a ControlPlan; errors name the file and key."""
    values = dict(values)
    if "sensor_x_m" not in values:
        raise ConfigError("missing required key", file=file, key="control.sensor_x_m",
                          allowed="the vibrometer point the controller uses, in m from the left grip")
    try:
        ring = dict(values.pop("ring_down", {}))
        if "modes" in ring:
            ring["modes"] = tuple(ring["modes"])
        values["ring_down"] = RingDownTests(**ring)
        values["frf"] = FrfTests(**values.pop("frf", {}))
        if "controller" in values:
            values["controller"] = tuple(values["controller"])
        return ControlPlan(**values)
    except ConfigError as exc:
        raise ConfigError(config_message(exc), file=file, key=exc.key, value=exc.value, allowed=exc.allowed) from exc


def _rebased(exc: ConfigError, file: str, table: str, rename: Mapping[str, str] | None = None) -> ConfigError:
    """The same error, naming the session file and the session-file key (``table.key``)."""
    short = (exc.key or "").split(".")[-1]
    inverse = {v: k for k, v in (rename or {}).items()}
    key = f"{table}.{inverse.get(short, short)}" if short else table
    return ConfigError(config_message(exc), file=file, key=key, value=exc.value, allowed=exc.allowed)


def _build(cls: type, values: Mapping[str, Any], file: str, table: str,
           rename: Mapping[str, str] | None = None) -> Any:
    try:
        return cls(**values)
    except ConfigError as exc:
        raise _rebased(exc, file, table, rename) from exc


def session_from_mapping(data: Mapping[str, Any], *, file: str | Path | None = None,
                         base_dir: str | Path | None = None) -> Session:
    """Validate a parsed session mapping (the TOML tables) into a :class:`Session`.

    Parameters
    ----------
    data : mapping
        Tables as in the module docstring.
    file : path, optional
        The session file, named in errors and used as the base for the rig path.
    base_dir : path, optional
        Base directory of a relative rig path (default: the session file's directory, else the cwd).

    Raises
    ------
    ConfigError
        Naming the file, the key, the value and what is allowed.
    """
    where = str(file) if file is not None else "<session>"
    tables = _validated_tables(data, where)
    sess = tables.get("session", {})
    if "rig" not in sess:
        raise ConfigError("missing required key", file=where, key="session.rig",
                          allowed="the rig file to use, relative to the session file (e.g. rigs/sim.toml)")
    base = Path(base_dir) if base_dir is not None else (Path(file).resolve().parent if file else Path.cwd())
    rig_path = _path_value(sess["rig"], where, "session.rig", "a rig file path")
    try:
        rig_path = (rig_path if rig_path.is_absolute() else base / rig_path).resolve()
        found = rig_path.is_file()
    except (OSError, RuntimeError) as exc:  # a symlink loop, a path the OS refuses
        raise ConfigError(f"rig file cannot be looked up: {getattr(exc, 'strerror', None) or exc}", file=where,
                          key="session.rig", value=sess["rig"], allowed="an existing rig file") from None
    if not found:
        raise ConfigError("rig file not found", file=where, key="session.rig", value=sess["rig"],
                          allowed=f"an existing rig file (looked for {rig_path})")
    seed = sess.get("seed")
    if seed is not None and seed < 0:
        raise ConfigError("seed must be >= 0", file=where, key="session.seed", value=seed, allowed="an integer >= 0")

    points = tables.get("points", {})
    control = _control_plan(tables["control"], where) if "control" in tables else None
    if control is not None and points:
        raise ConfigError("a closed-loop session measures at the controller's sensor point only: leave out "
                          "[points]", file=where, key="points", value=points,
                          allowed="no [points] table with [control] (the point is control.sensor_x_m)")
    if control is not None:
        xs: tuple[float, ...] = (control.sensor_x_m,)
    elif "x_m" in points and ("count" in points or "length_m" in points):
        raise ConfigError("give either x_m or count/length_m, not both", file=where, key="points.x_m",
                          value=points["x_m"], allowed="x_m alone, or count and length_m")
    elif "x_m" in points:
        xs = tuple(points["x_m"])
    else:
        try:
            xs = equally_spaced_points(points.get("count", 20), points.get("length_m", STRIP_LENGTH_M))
        except ConfigError as exc:
            raise _rebased(exc, where, "points") from exc

    tension = tables.get("tension", {})
    excitation = _build(ChirpSpec, tables.get("excitation", {}), where, "excitation")
    acquisition = _build(AcquisitionSettings, tables.get("acquisition", {}), where, "acquisition")
    quality_values = dict(tables.get("quality", {}))
    tension_keys = {"tolerance_N": "tension_tolerance_N", "max_drift_N": "max_tension_drift_N",
                    "max_departure_N": "max_tension_departure_N"}
    for src, dst in tension_keys.items():
        if src in tension:
            quality_values[dst] = tension[src]
    if "band_Hz" in quality_values:
        quality_values["band_Hz"] = tuple(quality_values["band_Hz"])
    try:
        quality = QualityGate(**quality_values)
    except ConfigError as exc:
        short = (exc.key or "").split(".")[-1]
        raise _rebased(exc, where, "tension" if short in tension_keys.values() else "quality",
                       tension_keys if short in tension_keys.values() else None) from exc
    plan_values: dict[str, Any] = {"x_m": xs, "tensions_N": tuple(tension.get("nominal_N", [10.5])),
                                   "excitation": excitation, "acquisition": acquisition, "quality": quality,
                                   "home_stage": tables.get("scan", {}).get("home_stage", True)}
    if "settle_s" in tension:
        plan_values["tension_settle_s"] = tension["settle_s"]
    try:
        plan = ScanPlan(**plan_values)
    except ConfigError as exc:
        # ScanPlan names its keys the session-file way already (points.x_m, tension.nominal_N, quality.band_Hz)
        raise ConfigError(config_message(exc), file=where, key=exc.key, value=exc.value, allowed=exc.allowed) from exc

    name = sess.get("name") or (Path(file).stem if file else "session")
    if len(name) > MAX_NAME_LENGTH or "\0" in name:
        raise ConfigError("session name too long or with a NUL character", file=where, key="session.name",
                          value=name, allowed=f"at most {MAX_NAME_LENGTH} characters")
    output_dir = _path_value(sess.get("output_dir", "runs"), where, "session.output_dir", "a folder path")
    _check_output_dir(output_dir, where, "session.output_dir")
    config = {"session": {"name": name, "description": sess.get("description", ""), "rig": str(rig_path),
                          "seed": seed, "output_dir": str(output_dir),
                          "file": str(Path(file).resolve()) if file else None},
              "plan": plan.as_dict(), "tables": plan_tables(plan, control)}
    if control is not None:
        config["control"] = {"tests": [t.as_dict() for t in control.tests()]}
    return Session(name=name, description=sess.get("description", ""), path=Path(file).resolve() if file else None,
                   rig_path=rig_path, seed=seed, output_dir=output_dir, plan=plan, config=config, control=control)


def plan_tables(plan: ScanPlan, control: ControlPlan | None = None) -> dict[str, dict[str, Any]]:
    """The session-file tables that build ``plan`` (and ``control``): the inverse of the loader."""
    q, acq = plan.quality, plan.acquisition
    tables: dict[str, dict[str, Any]] = {
        "points": {"x_m": list(plan.x_m)},
        "tension": {"nominal_N": list(plan.tensions_N), "settle_s": plan.tension_settle_s,
                    "tolerance_N": q.tension_tolerance_N, "max_drift_N": q.max_tension_drift_N,
                    "max_departure_N": q.max_tension_departure_N},
        "excitation": asdict(plan.excitation),
        "acquisition": asdict(acq),
        "quality": {"band_Hz": list(q.band_Hz), "min_coherence": q.min_coherence, "max_retries": q.max_retries,
                    "check_monitor": q.check_monitor, "coherence_quantile": q.coherence_quantile},
        "scan": {"home_stage": plan.home_stage},
    }
    if control is not None:
        del tables["points"]  # a closed-loop session's one point is control.sensor_x_m
        tables["control"] = control.as_table()
    return tables


def make_session(plan: ScanPlan, rig: str | Path, *, name: str = "session", seed: int | None = None,
                 output_dir: str | Path = "runs", description: str = "",
                 control: ControlPlan | None = None) -> Session:
    """A Session from a plan built in Python (what a session file would give; see sessions/tension_sweep.py).

    Parameters
    ----------
    plan : ScanPlan
    rig : path
        Rig file (relative paths from the current directory).
    name, seed, output_dir, description
        As the ``[session]`` keys.
    control : ControlPlan, optional
        A closed-loop session (the ``[control]`` table); the plan's points are then its sensor point.
    """
    tables: dict[str, Any] = {"session": {"name": name, "description": description, "rig": str(Path(rig).resolve()),
                                          "output_dir": str(output_dir)}, **plan_tables(plan, control)}
    if seed is not None:
        tables["session"]["seed"] = int(seed)
    return session_from_mapping(tables, base_dir=Path.cwd())


def load_session(path: str | Path) -> Session:
    """Read and validate a session TOML file (see the module docstring for its keys).

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML, unknown table or key, wrong type, value out of range, missing rig file.
    """
    p = Path(path)
    return session_from_mapping(read_toml(p, "session file"), file=p)


def session_from_archive_config(config: Mapping[str, Any], *, archive_dir: str | Path) -> Session:
    """Rebuild the Session an archive was recorded with (its ``session_config``), for ``--resume``."""
    try:
        tables = config["tables"]
        rig = config["session"]["rig"]
    except (KeyError, TypeError):
        raise ConfigError("the archive's session_config was not written by labstand run", file=str(archive_dir),
                          key="session_config", allowed="an archive created by `labstand run`") from None
    data: dict[str, Any] = {t: dict(v) for t, v in tables.items() if t != "session"}
    stored = config["session"]
    data["session"] = {k: stored[k] for k in ("name", "description", "seed", "output_dir")
                       if stored.get(k) is not None}
    data["session"]["rig"] = rig
    original = config["session"].get("file")
    return session_from_mapping(data, file=original or Path(archive_dir) / "session.json",
                                base_dir=Path(rig).parent)
