"""Optional abilities the orchestrator looks for on a rig, beyond the standard roles.

None of the hal roles can *set* the strip tension or *wait* without a wall clock. Some rigs can: the
simulated world sets its tension and runs on a virtual clock. A backend offers such an ability by
implementing one of these runtime-checkable protocols on any of its instruments, or on an object it
puts in ``BackendContext.shared``; :func:`find_capability` finds it. The orchestrator never needs to
know which backend it talks to.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from collections.abc import Callable
from typing import Any, Protocol, TypeVar, runtime_checkable

from labstand.rig.registry import is_simulated_backend

log = logging.getLogger(__name__)

T = TypeVar("T")


@runtime_checkable
class TensionActuator(Protocol):
    """Something that sets the strip tension itself (a motorized grip, or the simulated world)."""

    def set_tension_N(self, tension_N: float) -> None:
        """Set the strip tension to ``tension_N`` newtons and return when it is applied."""
        ...


@runtime_checkable
class SettleClock(Protocol):
    """The clock the rig's physics runs on: waiting ``seconds`` lets the strip settle by that much.

    On a real rig this is the wall clock; a simulated rig advances its virtual clock instantly.
    """

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of rig time pass."""
        ...

    def now_s(self) -> float:
        """Current rig time, s."""
        ...


class WallClock:
    """Real time: waits on an Event, so Ctrl-C interrupts a long settle at once."""

    def __init__(self) -> None:
        self._never = threading.Event()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._never.wait(seconds)

    def now_s(self) -> float:
        return time.monotonic()


def _candidates(rig: Any, first_role: str | None) -> Iterator[Any]:
    roles = list(getattr(rig, "roles", ()))
    if first_role in roles:
        roles.remove(first_role)
        roles.insert(0, first_role)
    for role in roles:
        yield rig.get(role)
    context = getattr(rig, "context", None)
    shared = getattr(context, "shared", None)
    if isinstance(shared, dict):
        yield from shared.values()


def find_capability(rig: Any, protocol: type[T], *, prefer_role: str | None = None) -> T | None:
    """The first instrument (``prefer_role`` first) or shared backend object implementing ``protocol``."""
    for candidate in _candidates(rig, prefer_role):
        if isinstance(candidate, protocol):
            log.debug("capability %s provided by %s", protocol.__name__, type(candidate).__name__)
            return candidate
    return None


def find_clock(rig: Any) -> SettleClock | None:
    """The rig's own clock: an instrument or shared object that is a :class:`SettleClock`, or has one as
    its ``clock`` attribute (a simulated world keeps its virtual clock there)."""
    direct = find_capability(rig, SettleClock)
    if direct is not None:
        return direct
    for candidate in _candidates(rig, None):
        clock = getattr(candidate, "clock", None)
        if isinstance(clock, SettleClock):
            log.debug("settle clock: %s.clock", type(candidate).__name__)
            return clock
    return None


def simulated_roles(rig: Any) -> tuple[str, ...]:
    """The roles of an opened rig that are simulated: the instrument says so (attribute ``simulated =
    True``), or its backend factory does (``factory.simulated = True``, see labstand.rig.registry), or the
    backend is named ``sim``."""
    config = getattr(rig, "config", None)
    configured = getattr(config, "roles", None) or {}
    out = []
    for role in getattr(rig, "roles", ()):
        rc = configured.get(role)
        if (getattr(rig.get(role), "simulated", False) is True
                or (rc is not None and (is_simulated_backend(rc.factory) or rc.backend == "sim"))):
            out.append(role)
    return tuple(out)


def simulation_of(roles: Any, simulated: tuple[str, ...]) -> bool | str:
    """What the archive records as ``simulated``: True when every role is simulated, False when none is,
    ``"mixed"`` otherwise (then ``simulated_roles`` says which)."""
    roles = tuple(roles)
    if roles and set(simulated) >= set(roles):
        return True
    return "mixed" if simulated else False


@runtime_checkable
class Reseedable(Protocol):
    """A backend whose random draws (simulated noise) come from a generator the session seeds."""

    def reseed(self, seed: int) -> None:
        """Restart the backend's one ``numpy.random.Generator`` from ``seed``."""
        ...


@runtime_checkable
class InitialCondition(Protocol):
    """A strip whose state can be set: a simulated world (a real strip cannot be put into a shape)."""

    def set_initial_displacement(self, w_of_x: Callable[[Any], Any]) -> None:
        """Put the strip at rest in the displacement ``w_of_x(x_m) -> w [m]`` (zero velocity) now."""
        ...
