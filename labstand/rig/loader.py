"""Reading and validating rig files: everything is checked before any connection is made."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from labstand.errors import ConfigError
from labstand.rig.registry import find_backend, is_simulated_backend, schema_of
from labstand.rig.schema import Field, TableSchema

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

ROLES: tuple[str, ...] = ("chirp_source", "amplifier", "vibrometer", "load_cell", "scan_stage", "daq")

#: Largest rig or session file read, bytes: far above any real one, small enough to parse at once.
MAX_CONFIG_FILE_BYTES = 4 * 1024 * 1024

BIMORPH_SCHEMA = TableSchema({
    "rated_voltage_V": Field("float", required=True, min=0.0, min_exclusive=True, max=1e4,
                             doc="largest voltage the bimorph may see, V"),
    "capacitance_F": Field("float", min=0.0, min_exclusive=True, max=1e-3,
                           doc="bimorph capacitance, F (required with a real amplifier or chirp source)"),
})
#: The budget keys of [bimorph] every rig with a drive must give (see :func:`check_voltage_budget`).
BUDGET_KEYS: tuple[str, ...] = ("rated_voltage_V", "capacitance_F")
CONDITIONING_CHANNELS: tuple[str, ...] = ("drive_monitor", "velocity", "drive_out")
CONDITIONING_SCHEMA = TableSchema({
    "low_pass_kind": Field("str", default="butterworth", choices=("butterworth", "bessel"),
                           doc="response of the analog low-pass ahead of the DAQ (Ithaco 4302: CHECK)"),
    "low_pass_order": Field("int", default=4, min=1, max=10, doc="filter order (CHECK)"),
    "low_pass_cutoff_Hz": Field("float", required=True, min=1.0, max=1e6, doc="-3 dB frequency, Hz"),
    "channels": Field("str_list", default=["drive_monitor", "velocity"], choices=CONDITIONING_CHANNELS,
                      doc="DAQ channels that pass through it; the same filter must be on the drive reference "
                          "and the velocity, or its response enters the FRF"),
})
RIG_SCHEMA = TableSchema({
    "name": Field("str", doc="a name for the rig"),
    "description": Field("str"),
    "allow_missing_limits": Field("bool", default=False,
                                  doc="a fully simulated rig may leave out [bimorph] limits (recorded in the "
                                      "archive); refused when the amplifier or chirp source is real"),
})


@dataclass(frozen=True)
class RoleConfig:
    """One validated role table: its backend, the factory and the keys (defaults filled in)."""

    role: str
    backend: str
    settings: Mapping[str, Any]
    factory: Callable[..., Any]


@dataclass(frozen=True)
class RigConfig:
    """A validated rig file.

    Attributes
    ----------
    path : Path or None
        Where it came from.
    roles : Mapping[str, RoleConfig]
        Present roles, in ``ROLES`` order.
    bimorph : Mapping[str, float] or None
        ``rated_voltage_V`` and optionally ``capacitance_F``.
    conditioning : Mapping[str, Any] or None
        The analog low-pass ahead of the DAQ (``[conditioning]``): kind, order, cutoff, channels.
    rig : Mapping[str, str]
        The optional ``[rig]`` table (name, description).
    """

    path: Path | None
    roles: Mapping[str, RoleConfig]
    bimorph: Mapping[str, float] | None
    rig: Mapping[str, Any]
    conditioning: Mapping[str, Any] | None = None

    def snapshot(self) -> dict[str, Any]:
        """A JSON-serializable copy of the configuration, for the session archive."""
        out: dict[str, Any] = {"rig": dict(self.rig), "path": str(self.path) if self.path else None}
        if self.bimorph is not None:
            out["bimorph"] = dict(self.bimorph)
        if self.conditioning is not None:
            out["conditioning"] = _plain(self.conditioning)
        for role, rc in self.roles.items():
            out[role] = {"backend": rc.backend, **_plain(rc.settings)}
        return out


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def load_rig(path: str | Path, *, backends: Mapping[str, Callable[..., Any]] | None = None,
             allowed_visa_libraries: Collection[str] = ()) -> RigConfig:
    """Read and validate a TOML rig file.

    Parameters
    ----------
    path : str or Path
        The rig file.
    backends : Mapping[str, factory], optional
        Extra factories by name, looked up before the entry points (tests, lab scripts).
    allowed_visa_libraries : collection of str
        VISA library paths the operator allowed on the command line (``--allow-visa-library``) besides the
        known implementations; a rig file alone can never make pyvisa load a native library.

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML, unknown table or key, wrong type, bad port, value out of limits, a
        missing voltage-budget limit.
    """
    p = Path(path)
    return validate_rig(read_toml(p, "rig file"), path=p, backends=backends,
                        allowed_visa_libraries=allowed_visa_libraries)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """Parse a UTF-8 TOML file; ConfigError naming the file when it cannot be read or is not TOML.

    ``what`` says which kind of file it is in the message (``"rig file"``, ``"session file"``).
    """
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_CONFIG_FILE_BYTES + 1)
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise ConfigError(f"cannot read {what}: {getattr(exc, 'strerror', None) or exc}", file=str(path)) from exc
    if len(raw) > MAX_CONFIG_FILE_BYTES:
        raise ConfigError(f"{what} is larger than {MAX_CONFIG_FILE_BYTES // 2**20} MiB: not a {what}",
                          file=str(path))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ConfigError(f"not UTF-8 text: byte {raw[exc.start]:#04x} at line {line} (byte offset {exc.start}); "
                          "save the file as UTF-8", file=str(path)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(path)) from exc
    except RecursionError:  # arrays or inline tables nested thousands deep
        raise ConfigError("not valid TOML: nested too deeply", file=str(path)) from None


def actuator_capacitance_F(amplifier: Mapping[str, Any], bimorph: Mapping[str, Any] | None) -> float | None:
    """The capacitance the current check uses, F: the larger of ``[amplifier].capacitance_F`` and
    ``[bimorph].capacitance_F`` (so a second value can only tighten the check, never weaken it)."""
    values = [float(v) for v in (amplifier.get("capacitance_F"), (bimorph or {}).get("capacitance_F"))
              if v is not None]
    return max(values) if values else None


def check_voltage_budget(roles: Mapping[str, RoleConfig], bimorph: Mapping[str, Any] | None,
                         rig: Mapping[str, Any], file: str) -> None:
    """The one voltage budget no rig file can weaken.

    A rig with a chirp source needs an amplifier (the budget lives there); a rig with a chirp source or an
    amplifier needs ``[bimorph] rated_voltage_V`` and ``capacitance_F``. Only a rig whose drive roles are all
    simulated may leave them out, and only by saying ``allow_missing_limits = true`` in ``[rig]``.

    Raises
    ------
    ConfigError
        Naming the table and key that is missing.
    """
    drive = [r for r in ("chirp_source", "amplifier") if r in roles]
    real = [r for r in drive if not is_simulated_backend(roles[r].factory)]
    waived = bool(rig.get("allow_missing_limits", False))
    if waived and real:
        raise ConfigError(f"only a rig whose drive is simulated may leave out limits; [{real[0]}] uses the real "
                          f"backend '{roles[real[0]].backend}'", file=file, key="rig.allow_missing_limits",
                          value=True, allowed="false (give [bimorph] rated_voltage_V and capacitance_F)")
    if not drive:
        return
    if "chirp_source" in roles and "amplifier" not in roles and not waived:
        raise ConfigError("a chirp source needs an [amplifier] table: the voltage budget (gain, output and "
                          "current limits) lives there", file=file, key="amplifier",
                          allowed="an [amplifier] table, e.g. backend = \"trek50_750\"")
    missing = [k for k in BUDGET_KEYS if bimorph is None or k not in bimorph]
    if not missing:
        return
    key = f"bimorph.{missing[0]}"
    what = {"rated_voltage_V": "the bimorph's rated voltage, V", "capacitance_F": "the bimorph's capacitance, F"}
    if real:
        raise ConfigError(f"missing required key: the voltage budget needs it whenever the rig has a real "
                          f"amplifier or chirp source ([{real[0]}] backend '{roles[real[0]].backend}')",
                          file=file, key=key, allowed=f"{what[missing[0]]} > 0")
    if not waived:
        raise ConfigError("missing required key: the voltage budget needs it; a fully simulated rig may leave "
                          "it out only with allow_missing_limits = true in [rig]", file=file, key=key,
                          allowed=f"{what[missing[0]]} > 0")
    log.warning("%s: simulated rig without %s (allow_missing_limits = true): those budget checks are off",
                file, ", ".join(f"bimorph.{k}" for k in missing))


def validate_rig(data: Mapping[str, Any], *, path: Path | None = None,
                 backends: Mapping[str, Callable[..., Any]] | None = None,
                 allowed_visa_libraries: Collection[str] = ()) -> RigConfig:
    """Validate an already parsed rig mapping (see :func:`load_rig`)."""
    file = str(path) if path is not None else "<rig>"
    allowed_tables = ("rig", "bimorph", "conditioning", *ROLES)
    for key, value in data.items():
        if key not in allowed_tables:
            raise ConfigError("unknown table", file=file, key=key, value=value if not isinstance(value, Mapping)
                              else None, allowed=", ".join(allowed_tables))
    rig = RIG_SCHEMA.validate(data.get("rig", {}), file=file, prefix="rig")
    bimorph = (BIMORPH_SCHEMA.validate(data["bimorph"], file=file, prefix="bimorph")
               if "bimorph" in data else None)
    conditioning = (CONDITIONING_SCHEMA.validate(data["conditioning"], file=file, prefix="conditioning")
                    if "conditioning" in data else None)
    roles: dict[str, RoleConfig] = {}
    for role in ROLES:
        if role not in data:
            continue
        table = data[role]
        if not isinstance(table, Mapping):
            raise ConfigError("must be a table", file=file, key=role, value=table, allowed=f"[{role}] table")
        name = table.get("backend")
        if not isinstance(name, str) or not name:
            raise ConfigError("missing or empty backend name", file=file, key=f"{role}.backend", value=name,
                              allowed="a backend name string, e.g. backend = \"sim\"")
        factory = find_backend(name, backends=backends, file=file, key=f"{role}.backend", role=role)
        rest = {k: v for k, v in table.items() if k != "backend"}
        schema = schema_of(factory)
        if schema is None:
            log.warning("%s: backend %r declares no schema; [%s] keys are not checked", file, name, role)
            settings = dict(rest)
        elif role not in schema:
            raise ConfigError(f"backend '{name}' does not provide role '{role}'", file=file,
                              key=f"{role}.backend", value=name, allowed="roles " + ", ".join(sorted(schema)))
        else:
            settings = schema[role].validate(rest, file=file, prefix=role,
                                             allowed_visa_libraries=allowed_visa_libraries)
        roles[role] = RoleConfig(role=role, backend=name, settings=_freeze(settings), factory=factory)
    check_voltage_budget(roles, bimorph, rig, file)
    config = RigConfig(path=path, roles=MappingProxyType(roles),
                       bimorph=MappingProxyType(bimorph) if bimorph is not None else None,
                       rig=MappingProxyType(rig),
                       conditioning=_freeze(conditioning) if conditioning is not None else None)
    # whole-rig checks a backend declares (e.g. the simulation refusing to ignore a real stage)
    checked: list[Callable[..., Any]] = []
    for rc in roles.values():
        check = getattr(rc.factory, "check_rig", None)
        if callable(check) and rc.factory not in checked:
            checked.append(rc.factory)
            check(config, file)
    return config


def validate_snapshot(snapshot: Mapping[str, Any], *, file: str,
                      backends: Mapping[str, Callable[..., Any]] | None = None,
                      allowed_visa_libraries: Collection[str] = ()) -> RigConfig:
    """Validate a rig configuration as :meth:`RigConfig.snapshot` stored it (an archive's ``rig_config``),
    exactly like a new rig file: a doctored archive gets no more trust than a rig file."""
    if not isinstance(snapshot, Mapping):
        raise ConfigError("the stored rig configuration is not a table", file=file, key="rig_config",
                          value=type(snapshot).__name__, allowed="a rig configuration written by labstand run")
    data = {k: v for k, v in snapshot.items() if k != "path"}
    return validate_rig(data, path=Path(file), backends=backends, allowed_visa_libraries=allowed_visa_libraries)
