"""A tiny declarative schema for rig-file tables: backends declare their keys with it.

A backend factory may carry ``factory.schema = {role: TableSchema(...)}``; the loader then rejects unknown
keys, wrong types and out-of-range values before any connection is made, naming file, key, value and
what is allowed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labstand.errors import ConfigError

_SERIAL_PORT = re.compile(r"^(COM[1-9]\d*|/dev/[A-Za-z0-9_./-]+|(loop|socket|rfc2217|spy|hwgrep|alt)://.*)$")
_VISA_RESOURCE = re.compile(r"^(GPIB|USB|TCPIP|ASRL|PXI|VXI|VICP)\d*::.+$", re.IGNORECASE)

KINDS = ("str", "int", "float", "bool", "serial_port", "visa_resource", "visa_library", "float_list", "str_list",
         "table")

#: pyvisa implementations a rig file may name: the system VISA ('' or '@ivi', formerly '@ni'), pyvisa-py and
#: pyvisa-sim (optionally with its YAML file). Anything else is a native library that pyvisa would load and
#: run, so it needs the command line's ``--allow-visa-library PATH``.
KNOWN_VISA_LIBRARIES: tuple[str, ...] = ("", "@ivi", "@ni", "@py", "@sim")
_VISA_SIM_FILE = re.compile(r"^[^\0]+\.ya?ml@sim$", re.IGNORECASE)
#: Longest string value a rig file may hold (a port, a resource, a name), characters.
MAX_STRING_LENGTH = 1024


@dataclass(frozen=True)
class Field:
    """One key of a rig-file table.

    Parameters
    ----------
    kind : str
        One of ``KINDS``. ``float`` accepts integers; ``table`` needs ``schema``.
    required : bool
        Missing key is an error (else ``default`` is filled in).
    default : object
        Value used when the key is absent (None: left out).
    min, max : float or None
        Inclusive numeric bounds (for lists: per element).
    min_exclusive : bool
        ``min`` itself is not allowed (a limit or a capacitance that must be > 0).
    choices : tuple or None
        Allowed values.
    schema : TableSchema or None
        Sub-table schema for ``kind="table"``.
    doc : str
        One line for the rig-file documentation; say CHECK when a value is unconfirmed.
    """

    kind: str
    required: bool = False
    default: Any = None
    min: float | None = None
    max: float | None = None
    choices: tuple[Any, ...] | None = None
    schema: "TableSchema | None" = None
    doc: str = ""
    min_exclusive: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown field kind {self.kind!r}; kinds are {KINDS}")
        if self.kind == "table" and self.schema is None:
            raise ValueError("a table field needs a schema")


@dataclass(frozen=True)
class TableSchema:
    """Keys of one table plus an optional whole-table check ``check(values, file, prefix)``."""

    fields: Mapping[str, Field]
    check: Callable[[dict[str, Any], str, str], None] | None = None
    allow_extra: bool = False

    def validate(self, table: Mapping[str, Any], *, file: str, prefix: str,
                 allowed_visa_libraries: Collection[str] = ()) -> dict[str, Any]:
        """Return a new dict with defaults filled in; raise ConfigError on the first problem.

        ``allowed_visa_libraries`` are VISA library paths the command line allowed besides
        :data:`KNOWN_VISA_LIBRARIES`.
        """
        if not isinstance(table, Mapping):
            raise ConfigError("must be a table", file=file, key=prefix, value=table, allowed="a TOML table")
        out: dict[str, Any] = {}
        for key, value in table.items():
            if key not in self.fields:
                if self.allow_extra:
                    out[key] = value
                    continue
                raise ConfigError("unknown key", file=file, key=f"{prefix}.{key}", value=value,
                                  allowed=", ".join(sorted(self.fields)) or "no keys")
            out[key] = _validate_value(self.fields[key], value, file, f"{prefix}.{key}", allowed_visa_libraries)
        for key, spec in self.fields.items():
            if key in out:
                continue
            if spec.required:
                raise ConfigError("missing required key", file=file, key=f"{prefix}.{key}",
                                  allowed=spec.doc or spec.kind)
            if spec.kind == "table" and spec.schema is not None:
                out[key] = spec.schema.validate({}, file=file, prefix=f"{prefix}.{key}",
                                                allowed_visa_libraries=allowed_visa_libraries)
            elif spec.default is not None:
                out[key] = spec.default
        if self.check is not None:
            self.check(out, file, prefix)
        return out


def _describe(spec: Field) -> str:
    if spec.choices is not None:
        return ", ".join(repr(c) for c in spec.choices)
    bounds = []
    if spec.min is not None:
        bounds.append(f"{'>' if spec.min_exclusive else '>='} {spec.min:g}")
    if spec.max is not None:
        bounds.append(f"<= {spec.max:g}")
    text = {"serial_port": "a serial port like COM3, /dev/ttyUSB0 (a pyserial URL like loop:// needs "
                           "allow_url = true)",
            "visa_resource": "a VISA resource like USB0::0x0957::0x2807::MY123::INSTR or TCPIP0::host::INSTR",
            "visa_library": "'' (system VISA), '@ivi', '@py' (pyvisa-py), '@sim' or 'file.yaml@sim'; another "
                            "library only with --allow-visa-library PATH on the command line",
            "float_list": "a list of numbers", "str_list": "a list of strings"}.get(spec.kind, spec.kind)
    return " ".join([text, *bounds])


def visa_library_allowed(value: str, allowed: Collection[str] = ()) -> bool:
    """Whether a rig file may name ``value`` as its pyvisa library (see :data:`KNOWN_VISA_LIBRARIES`)."""
    if value in KNOWN_VISA_LIBRARIES or _VISA_SIM_FILE.match(value) or value in allowed:
        return True
    try:
        resolved = Path(value).resolve()
        return any(resolved == Path(a).resolve() for a in allowed)
    except (OSError, ValueError, RuntimeError):  # not a usable path at all
        return False


def _validate_value(spec: Field, value: Any, file: str, key: str,
                    allowed_visa_libraries: Collection[str] = ()) -> Any:
    def bad(msg: str) -> ConfigError:
        return ConfigError(msg, file=file, key=key, value=value, allowed=_describe(spec))

    kind = spec.kind
    if kind == "table":
        assert spec.schema is not None
        return spec.schema.validate(value, file=file, prefix=key, allowed_visa_libraries=allowed_visa_libraries)
    if kind in ("float_list", "str_list"):
        if not isinstance(value, list) or not value:
            raise bad("must be a non-empty list")
        elem = Field("float" if kind == "float_list" else "str", min=spec.min, max=spec.max, choices=spec.choices,
                     min_exclusive=spec.min_exclusive)
        return [_validate_value(elem, v, file, f"{key}[{i}]") for i, v in enumerate(value)]
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("must be true or false")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("must be an integer")
    elif kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise bad("must be a finite number (not NaN or inf)")
    elif kind in ("str", "serial_port", "visa_resource", "visa_library"):
        if not isinstance(value, str):
            raise bad("must be a string")
        if "\0" in value or len(value) > MAX_STRING_LENGTH:
            raise bad(f"must be a string without NUL characters, at most {MAX_STRING_LENGTH} characters long")
        if kind == "serial_port" and not _SERIAL_PORT.match(value):
            raise bad("is not a serial port")
        if kind == "visa_resource" and not _VISA_RESOURCE.match(value):
            raise bad("is not a VISA resource string")
        if kind == "visa_library" and not visa_library_allowed(value, allowed_visa_libraries):
            raise bad("is not a known VISA implementation: pyvisa would load and run this library")
    if spec.choices is not None and value not in spec.choices:
        raise bad("is not one of the allowed values")
    if kind in ("int", "float"):
        if spec.min is not None and (value < spec.min or (spec.min_exclusive and value == spec.min)):
            raise bad("is below the minimum" if value < spec.min else "must be greater than the minimum")
        if spec.max is not None and value > spec.max:
            raise bad("is above the maximum")
    return value


def serial_schema(*, baudrate: int, bytesize: int = 8, parity: str = "N", stopbits: float = 1,
                  timeout_s: float = 1.0, port_required: bool = True) -> TableSchema:
    """The ``[<role>.serial]`` sub-table: port and framing, with the instrument's usual defaults.

    A pyserial URL handler as the port (``loop://``, ``socket://``, ``rfc2217://``, ``spy://``) is refused
    unless the table says ``allow_url = true``; ``spy://`` with ``file=`` is always refused.
    """
    return TableSchema({
        "port": Field("serial_port", required=port_required, doc="serial port (COM3, /dev/ttyUSB0; a pyserial "
                                                                "URL such as loop:// only with allow_url)"),
        "allow_url": Field("bool", default=False, doc="accept a pyserial URL handler as the port (loop://, "
                                                      "socket://, rfc2217://, spy:// without file=)"),
        "baudrate": Field("int", default=baudrate,
                          choices=(1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)),
        "bytesize": Field("int", default=bytesize, choices=(5, 6, 7, 8)),
        "parity": Field("str", default=parity, choices=("N", "E", "O", "M", "S")),
        "stopbits": Field("float", default=float(stopbits), choices=(1.0, 1.5, 2.0)),
        "timeout_s": Field("float", default=timeout_s, min=0.01, max=60.0),
    }, check=_check_serial_url)


def is_serial_url(port: str) -> bool:
    """Whether ``port`` names a pyserial URL handler (``loop://``, ``socket://``, ``spy://`` …), not a device."""
    return "://" in port


def check_serial_url(port: str, *, allow_url: bool) -> str | None:
    """Why ``port`` may not be opened, or None. A URL handler is not a device: it may loop back, open a
    TCP connection (``socket://``, ``rfc2217://``) or write a file (``spy://…?file=``), so it needs the rig
    file's explicit ``allow_url = true``; ``spy://`` with ``file=`` is never allowed (it writes outside the
    archive, truncating whatever file it names)."""
    if not is_serial_url(port):
        return None
    if not allow_url:
        return ("is a pyserial URL handler, not a serial device; set allow_url = true in the same "
                "serial table to use it (loop:// loops back, socket:// and rfc2217:// open network connections)")
    scheme = port.split("://", 1)[0].lower()
    if scheme == "spy" and "file=" in port.split("?", 1)[-1]:
        return "spy:// with file= writes a file outside the archive; leave file= out (spy:// then logs to stderr)"
    return None


def _check_serial_url(values: dict[str, Any], file: str, prefix: str) -> None:
    port = values.get("port")
    refused = check_serial_url(port, allow_url=values.get("allow_url", False)) if isinstance(port, str) else None
    if refused is not None:
        raise ConfigError(refused, file=file, key=f"{prefix}.port", value=port,
                          allowed="a serial device, or a pyserial URL with allow_url = true")


def require_less(lo_key: str, hi_key: str) -> Callable[[dict[str, Any], str, str], None]:
    """A table check: ``values[lo_key] < values[hi_key]`` when both are present."""

    def check(values: dict[str, Any], file: str, prefix: str) -> None:
        if lo_key in values and hi_key in values and not values[lo_key] < values[hi_key]:
            raise ConfigError(f"must be greater than {prefix}.{lo_key} = {values[lo_key]!r}", file=file,
                              key=f"{prefix}.{hi_key}", value=values[hi_key], allowed=f"> {values[lo_key]!r}")

    return check

