"""Setting the tension of a block: by the rig itself, by the operator (prompted), or assumed.

On the real rig the operator turns the tensioner until the load cell reads the block's tension, then
confirms; :class:`OperatorTension` prompts for that and shows the live reading. A rig whose backend
implements :class:`~labstand.scan.capabilities.TensionActuator` (the simulated world) is set directly.
With ``assume=True`` (``--yes``/``--assume-tension``) nobody is asked: the tension already on the strip
must be within the block's band, which is checked.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from labstand.errors import LabstandError
from labstand.hal.records import finite_reading
from labstand.scan.capabilities import SettleClock, TensionActuator, find_capability

log = logging.getLogger(__name__)

Prompt = Callable[[str], str]


class TensionNotSetError(LabstandError):
    """The block's tension could not be set or confirmed; nothing was measured at it."""


@dataclass(frozen=True)
class TensionSet:
    """How a block's tension was established.

    Attributes
    ----------
    method : str
        ``'actuator'``, ``'operator'`` or ``'assumed'``.
    reading_N : float
        Load-cell reading once set and settled, N.
    """

    method: str
    reading_N: float


def stdin_is_interactive() -> bool:
    """True when a person can answer a prompt on stdin."""
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):
        return False


class TensionSetter:
    """Sets each block's tension by the best means the rig offers.

    Parameters
    ----------
    rig : Rig
    clock : SettleClock
        Waited on for ``settle_s`` after a change.
    tolerance_N : float
        Accepted |reading - nominal|.
    assume : bool
        Do not prompt: use the tension on the strip (checked against the band).
    prompt : callable, optional
        ``prompt(text) -> answer`` (default :func:`input`); required to be usable when the rig cannot set
        the tension and ``assume`` is False.
    interactive : bool, optional
        Whether prompting is possible (default: stdin is a terminal).
    max_prompts : int
        How many times the operator is asked again when the reading is outside the band.
    """

    def __init__(self, rig: Any, clock: SettleClock, *, tolerance_N: float, assume: bool = False,
                 prompt: Prompt | None = None, interactive: bool | None = None, max_prompts: int = 5,
                 simulated: bool = False) -> None:
        self.rig = rig
        self.clock = clock
        self.tolerance_N = tolerance_N
        self.assume = assume
        self.actuator: TensionActuator | None = find_capability(rig, TensionActuator, prefer_role="load_cell")
        self.prompt = prompt if prompt is not None else input
        self.interactive = stdin_is_interactive() if interactive is None else interactive
        self.max_prompts = max_prompts
        self.simulated = simulated

    @property
    def method(self) -> str:
        if self.actuator is not None:
            return "actuator"
        return "assumed" if self.assume else "operator"

    def ensure_possible(self) -> None:
        """Fail before anything moves if the tension will need a person who is not there."""
        if self.method == "operator" and not self.interactive:
            raise TensionNotSetError(
                "this rig cannot set the tension itself and stdin is not interactive, so the operator cannot "
                "be asked to set it; run from a terminal, or pass --yes (--assume-tension) to measure at the "
                "tension already on the strip (it must be within the block's tolerance)")

    def _read(self) -> float:
        return finite_reading(self.rig.load_cell.read_tension_N(), role="load_cell", quantity="tension reading")

    def _in_band(self, reading: float, nominal: float) -> bool:
        return abs(reading - nominal) <= self.tolerance_N

    def set(self, tension_N: float, settle_s: float) -> TensionSet:
        """Establish ``tension_N`` on the strip and return the settled reading.

        Raises
        ------
        TensionNotSetError
            If the reading is not within tolerance (after the operator's tries, or when assumed).
        """
        if self.actuator is not None:
            self.actuator.set_tension_N(tension_N)
            self.clock.sleep(settle_s)
            reading = self._read()
            if not self._in_band(reading, tension_N):
                raise TensionNotSetError(f"the rig was set to {tension_N:g} N but the load cell reads "
                                         f"{reading:.3f} N (tolerance {self.tolerance_N:g} N)")
            return TensionSet("actuator", reading)
        if self.assume:
            self.clock.sleep(settle_s)
            reading = self._read()
            if not self._in_band(reading, tension_N):
                if self.simulated:
                    raise TensionNotSetError(
                        f"the simulated rig cannot set its tension (no backend object implements "
                        f"labstand.scan.TensionActuator) and its strip reads {reading:.3f} N, not {tension_N:g} "
                        f"+/- {self.tolerance_N:g} N; measure at the world's tension or give the sim a tensioner")
                raise TensionNotSetError(f"--assume-tension: the load cell reads {reading:.3f} N, not "
                                         f"{tension_N:g} +/- {self.tolerance_N:g} N; set the tension first")
            return TensionSet("assumed", reading)
        self.ensure_possible()
        reading = self._read()
        for _ in range(self.max_prompts):
            answer = self.prompt(f"Set the strip tension to {tension_N:g} N (load cell now reads {reading:.2f} N), "
                                 f"then press Enter (q to stop): ")
            if answer.strip().lower() in ("q", "quit", "stop"):
                raise TensionNotSetError(f"the operator stopped the session at the {tension_N:g} N block")
            self.clock.sleep(settle_s)
            reading = self._read()
            if self._in_band(reading, tension_N):
                return TensionSet("operator", reading)
            log.warning("load cell reads %.3f N, outside %g +/- %g N", reading, tension_N, self.tolerance_N)
        raise TensionNotSetError(f"tension still {reading:.3f} N after {self.max_prompts} tries; wanted "
                                 f"{tension_N:g} +/- {self.tolerance_N:g} N")
