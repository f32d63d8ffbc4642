"""Finding backends by name through the ``labstand.backends`` entry-point group.

An entry point's value is a factory ``factory(role, config, context) -> instrument``. The factory may
carry ``factory.schema``: a mapping role → :class:`labstand.rig.schema.TableSchema` declaring the keys
it accepts in each role table (and, by its keys, the roles it provides). Without a schema the table is
passed through unchecked. ``factory.simulated = True`` says its instruments are not hardware (the
archive records it per role; a simulated drive may waive missing limits). ``factory.check_rig(config,
file)`` is called once the whole rig file is validated, for checks across roles (ConfigError). There is no global mutable registry: callers (tests, a lab script) pass extra
factories explicitly with ``backends=``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Protocol

from labstand.errors import ConfigError

if TYPE_CHECKING:
    from labstand.rig.loader import RigConfig
    from labstand.rig.schema import TableSchema

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "labstand.backends"


@dataclass
class BackendContext:
    """What a factory gets besides its own table.

    Attributes
    ----------
    rig_path : Path or None
        The rig file (None for a config built in memory).
    rig : RigConfig
        The whole validated rig configuration.
    shared : dict
        One dict per opened rig, shared by every backend of every role: put one object here when several
        roles must talk to the same thing (one DAQ device, one simulated world). Key by backend name.
    instruments : dict
        The instruments built so far, by role, in ``ROLES`` order (a simulated DAQ reads the real stage
        it follows from here, at burst time).
    """

    rig_path: Path | None
    rig: "RigConfig"
    shared: dict[str, Any] = field(default_factory=dict)
    instruments: dict[str, Any] = field(default_factory=dict)


class BackendFactory(Protocol):
    def __call__(self, role: str, config: Mapping[str, Any], context: BackendContext) -> Any: ...


def schema_of(factory: Callable[..., Any]) -> "Mapping[str, TableSchema] | None":
    """The factory's declared schema (role → TableSchema), or None."""
    return getattr(factory, "schema", None)


def is_simulated_backend(factory: Callable[..., Any]) -> bool:
    """Whether a backend factory says its instruments are simulated (``factory.simulated = True``)."""
    return getattr(factory, "simulated", False) is True


def available_backends() -> list[str]:
    """Names registered in the entry-point group, sorted."""
    return sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})


def find_backend(name: str, *, backends: Mapping[str, Callable[..., Any]] | None = None,
                 file: str | None = None, key: str | None = None) -> Callable[..., Any]:
    """Return the factory called ``name``: from ``backends`` first, then from the entry points.

    Raises
    ------
    ConfigError
        No such backend, or its entry point does not load; names the rig file and key.
    """
    if backends and name in backends:
        return backends[name]
    matches = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not matches:
        known = sorted(set(available_backends()) | set(backends or {}))
        raise ConfigError("unknown backend", file=file, key=key, value=name,
                          allowed=", ".join(known) or "none installed (pip install -e . registers the drivers)")
    ep = matches[0]
    try:
        factory = ep.load()
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"backend entry point {ep.value!r} does not load: {exc}", file=file, key=key,
                          value=name) from exc
    if not callable(factory):
        raise ConfigError(f"backend entry point {ep.value!r} is not callable", file=file, key=key, value=name)
    return factory
