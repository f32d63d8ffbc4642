"""Provenance recorded in ``session.json``: software versions, host, and JSON-safe config snapshots."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import math
import os
import platform
import socket
import sys
from pathlib import PurePath
from typing import Any, Mapping

import numpy as np

from labstand.errors import ConfigError

#: Distributions whose versions go into every archive (missing ones are recorded as null).
TRACKED_DISTRIBUTIONS: tuple[str, ...] = (
    "labstand", "numpy", "scipy", "pandas", "h5py", "pyuff", "pyvisa", "pyvisa-py", "pyvisa-sim",
    "pyserial", "nidaqmx", "matplotlib", "tomli",
)


def software_versions() -> dict[str, Any]:
    """Versions of Python, the tracked distributions and the HDF5 library.

    Returns
    -------
    dict
        ``{'python': '3.11.7 (...)', 'implementation': 'CPython', 'distributions': {name: version or None},
        'hdf5': '1.14.x'}``
    """
    import importlib.metadata  # here: 20 ms of imports (email, zipfile ...) that only a new archive needs

    distributions: dict[str, str | None] = {}
    for name in TRACKED_DISTRIBUTIONS:
        try:
            distributions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            distributions[name] = None
    import h5py  # local: keep importing this module cheap for the CLI

    return {
        "python": sys.version,
        "implementation": platform.python_implementation(),
        "distributions": distributions,
        "hdf5": h5py.version.hdf5_version,
    }


def host_info() -> dict[str, Any]:
    """Where the session ran: host name, OS, machine and process id."""
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "pid": os.getpid(),
    }


def to_jsonable(value: Any, *, key: str = "", file: str | None = None, nonfinite_as_null: bool = False) -> Any:
    """A JSON-safe copy of a configuration value (dicts, dataclasses, paths, numpy scalars/arrays …).

    ``nonfinite_as_null`` turns NaN/inf into null (for journal events, where NaN means "not measured")
    instead of raising.

    Raises
    ------
    ConfigError
        For values JSON cannot hold faithfully (non-finite floats, unknown objects), naming the key path.
    """
    where = key or "<root>"

    def sub(item: Any, item_key: str) -> Any:
        return to_jsonable(item, key=item_key, file=file, nonfinite_as_null=nonfinite_as_null)

    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return sub(value.value, key)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            if nonfinite_as_null:
                return None
            raise ConfigError("non-finite numbers cannot be archived faithfully in JSON", file=file,
                              key=where, value=value, allowed="finite numbers (or leave the key out)")
        return float(value)
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, (_dt.datetime, _dt.date, _dt.time)):
        return value.isoformat()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: sub(getattr(value, f.name), f"{key}.{f.name}".lstrip("."))
                for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError("mapping keys must be strings to be archived", file=file, key=where,
                                  value=k, allowed="str keys")
            out[k] = sub(v, f"{key}.{k}".lstrip("."))
        return out
    if isinstance(value, (list, tuple)):
        return [sub(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (set, frozenset)):
        return [sub(v, f"{key}[]") for v in sorted(value, key=repr)]
    if isinstance(value, np.generic):
        return sub(value.item(), key)
    if isinstance(value, np.ndarray):
        return sub(value.tolist(), key)
    raise ConfigError(f"cannot archive a value of type {type(value).__name__}", file=file, key=where,
                      value=value, allowed="JSON types, dataclasses, paths, datetimes, numpy scalars/arrays")
