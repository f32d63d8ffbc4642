"""Preflight: open every instrument of a rig, identify it and read its state; nothing moves or is energized."""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from labstand.rig.loader import RigConfig, load_rig
from labstand.rig.registry import BackendContext
from labstand.rig.rig import build_instrument

log = logging.getLogger(__name__)

_RESOURCE_KEYS = ("resource", "port", "device")


@dataclass(frozen=True)
class PreflightEntry:
    """The outcome for one role (``asdict`` gives the JSON form)."""

    role: str
    driver: str
    resource: str | None
    ok: bool
    identity: str | None
    state: dict[str, Any] | None
    error: str | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _resource_of(settings: Mapping[str, Any]) -> str | None:
    for key in _RESOURCE_KEYS:
        if isinstance(settings.get(key), str):
            return settings[key]
    serial = settings.get("serial")
    if isinstance(serial, Mapping) and isinstance(serial.get("port"), str):
        return serial["port"]
    return None


def preflight(rig: str | Path | RigConfig, *, backends: Mapping[str, Callable[..., Any]] | None = None,
              allowed_visa_libraries: Collection[str] = ()) -> list[PreflightEntry]:
    """Check every instrument of a rig; one failure does not stop the others.

    Raises ConfigError only if the rig file itself is invalid (then nothing is connected).
    """
    config = rig if isinstance(rig, RigConfig) else load_rig(rig, backends=backends,
                                                             allowed_visa_libraries=allowed_visa_libraries)
    context = BackendContext(rig_path=config.path, rig=config)
    entries: list[PreflightEntry] = []
    for role, rc in config.roles.items():
        identity = state = error = None
        instrument = None
        try:
            instrument = build_instrument(config, role, context)
            identity = instrument.identify()
            state = dict(instrument.read_state())
        # A lab's own backend may raise anything (VISA, serial, vendor errors); the report must cover all roles.
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            log.info("preflight %s failed: %s", role, error)
        finally:
            if instrument is not None:
                try:
                    instrument.close()
                except Exception as exc:  # report it, keep checking the other roles
                    error = error or f"close failed: {type(exc).__name__}: {exc}"
        entries.append(PreflightEntry(role=role, driver=rc.backend, resource=_resource_of(rc.settings),
                                      ok=error is None, identity=identity, state=state, error=error))
    return entries
