"""Finding backends by name through the ``labstand.backends`` entry-point group.

An entry point's value is a factory ``factory(role, config, context) -> instrument``. The factory may
carry ``factory.schema``: a mapping role → :class:`labstand.rig.schema.TableSchema` declaring the keys
it accepts in each role table (and, by its keys, the roles it provides). Without a schema the table is
passed through unchecked. ``factory.simulated = True`` says its instruments are not hardware (the
archive records it per role; a simulated drive may waive missing limits). ``factory.check_rig(config,
file)`` is called once the whole rig file is validated, for checks across roles (ConfigError).
``factory.offline_roles`` names the roles it builds without opening anything (configuration-only or
simulated instruments), which ``run --plan`` may build to check a plan. There is no global mutable registry: callers (tests, a lab script) pass extra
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


def builds_offline(factory: Callable[..., Any], role: str) -> bool:
    """True if ``factory`` builds ``role`` without touching hardware (its ``offline_roles`` name it):
    a configuration-only amplifier, a simulated instrument. ``run --plan`` builds only those."""
    return role in tuple(getattr(factory, "offline_roles", ()))


def is_simulated_backend(factory: Callable[..., Any]) -> bool:
    """Whether a backend factory says its instruments are simulated (``factory.simulated = True``)."""
    return getattr(factory, "simulated", False) is True


def available_backends() -> list[str]:
    """Names registered in the entry-point group, sorted."""
    return sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})


def backends_for_role(role: str, *, backends: Mapping[str, Callable[..., Any]] | None = None) -> list[str]:
    """Names of the installed backends (and of ``backends``) that provide ``role``, sorted.

    A backend provides the roles its schema names; one without a schema may provide any. A backend
    whose entry point does not load is left out (the rig file cannot use it either).
    """
    factories: dict[str, Callable[..., Any]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            factories.setdefault(ep.name, ep.load())
        except Exception as exc:  # noqa: BLE001 - a broken third-party backend must not hide the others
            log.debug("backend %s does not load: %s", ep.name, exc)
    factories.update(backends or {})
    return sorted(n for n, f in factories.items() if schema_of(f) is None or role in schema_of(f))


def find_backend(name: str, *, backends: Mapping[str, Callable[..., Any]] | None = None,
                 file: str | None = None, key: str | None = None, role: str | None = None) -> Callable[..., Any]:
    """Return the factory called ``name``: from ``backends`` first, then from the entry points.

    ``role`` (the rig-file table) narrows the backends an error message offers to those providing it.

    Raises
    ------
    ConfigError
        No such backend, or its entry point does not load; names the rig file and key.
    """
    if backends and name in backends:
        return backends[name]
    matches = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not matches:
        known = (backends_for_role(role, backends=backends) if role is not None
                 else sorted(set(available_backends()) | set(backends or {})))
        what = f"backends providing [{role}]: " if role is not None else ""
        raise ConfigError("unknown backend", file=file, key=key, value=name,
                          allowed=what + ", ".join(known) if known
                          else "none installed (pip install -e . registers the drivers)")
    ep = matches[0]
    try:
        factory = ep.load()
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"backend entry point {ep.value!r} does not load: {exc}", file=file, key=key,
                          value=name) from exc
    if not callable(factory):
        raise ConfigError(f"backend entry point {ep.value!r} is not callable", file=file, key=key, value=name)
    return factory
