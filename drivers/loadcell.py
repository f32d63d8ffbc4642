"""Load-cell meters over serial: Omega i-Series/INFINITY and Transducer Techniques DPM-3.

Both meters report in their own display units; :class:`Calibration` turns those into newtons:
``tension_N = newtons_per_unit · (reading − zero_units)``, where ``zero_units`` is the tare.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, replace
from typing import Any

from labstand.drivers._lines import GarbledReplyError, LineLink, parse_reading
from labstand.drivers.transport import Transport
from labstand.errors import InstrumentError
from labstand.hal.base import InstrumentBase

log = logging.getLogger(__name__)


class MeterOverrange(InstrumentError):
    """The meter reports overflow / overload."""


@dataclass(frozen=True)
class Calibration:
    """Meter units → N, plus the facts to archive with every session.

    Attributes
    ----------
    newtons_per_unit : float
        N per displayed unit (from the load cell's certificate and the meter scaling).
    zero_units : float
        Reading taken as zero (the tare), meter units.
    capacity_N, rated_output_mV_V, excitation_V : float or None
        Load-cell certificate data, recorded only.
    """

    newtons_per_unit: float = 1.0
    zero_units: float = 0.0
    capacity_N: float | None = None
    rated_output_mV_V: float | None = None
    excitation_V: float | None = None

    def to_newtons(self, reading_units: float) -> float:
        return self.newtons_per_unit * (reading_units - self.zero_units)


class _Meter(InstrumentBase):
    model = "meter"

    def __init__(self, transport: Transport, calibration: Calibration, timeout_s: float | None) -> None:
        self.calibration = calibration
        self._link = LineLink(transport, f"{self.model} at {transport.name}", write_terminator=b"\r",
                              read_terminator=b"\r", timeout_s=timeout_s)

    def reading_units(self) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def read_tension_N(self) -> float:
        return self.calibration.to_newtons(self.reading_units())

    def tare(self) -> None:
        self.calibration = replace(self.calibration, zero_units=self.reading_units())
        log.info("%s tared at %g units", self._link.instrument, self.calibration.zero_units)

    def identify(self) -> str:
        # Neither meter has an identity query: a reading proves it answers on this port and address.
        self.reading_units()
        return f"{self.model} at {self._link.transport.name}"

    def read_state(self) -> dict[str, Any]:
        units = self.reading_units()
        return {"reading_units": units, "tension_N": self.calibration.to_newtons(units),
                "newtons_per_unit": self.calibration.newtons_per_unit, "zero_units": self.calibration.zero_units,
                "capacity_N": self.calibration.capacity_N}

    def safe_state(self) -> None:
        """A meter drives nothing: no action."""

    def close(self) -> None:
        self._link.close()


_OMEGA_ERRORS = {"?43": "command error", "?46": "format error", "?50": "parity error", "?56": "address error"}


class OmegaISeries(_Meter):
    """LoadCell on an Omega i-Series / INFINITY meter.

    Sends ``*X01`` (RS-232) or ``*nnX01`` (RS-485 address ``nn``); the reply is ``X01075.4`` with echo on
    or ``075.4`` with echo off. ``?43/?46/?50/?56`` are errors, ``?+999999`` is overflow. A wrong
    recognition character gets no reply at all, which surfaces as InstrumentTimeout.

    CHECK: framing (commonly 9600 or 19200, 7-O-1) and the recognition character (``*``) are configurable.
    """

    model = "Omega i-Series"

    def __init__(self, transport: Transport, calibration: Calibration = Calibration(), *,
                 recognition: str = "*", address: int | None = None, timeout_s: float | None = None) -> None:
        super().__init__(transport, calibration, timeout_s)
        self.command = f"{recognition}{address:02d}X01" if address is not None else f"{recognition}X01"
        self._value = re.compile(r"^\s*(?:(?:\d{2})?X01)?\s*([-+]?\d*\.?\d+)\s*$")

    def reading_units(self) -> float:
        reply = self._link.query(self.command)
        text = reply.strip()
        if text in _OMEGA_ERRORS:
            raise InstrumentError(f"meter reports {_OMEGA_ERRORS[text]} {text}", instrument=self._link.instrument,
                                  command=self.command, reply=reply)
        if text.startswith("?+9999") or text.startswith("?-9999"):
            raise MeterOverrange("reading overflow: the load exceeds the meter's display range",
                                 instrument=self._link.instrument, command=self.command, reply=reply)
        m = self._value.match(text)
        if not m:
            raise GarbledReplyError("reply is not a reading", instrument=self._link.instrument,
                                    command=self.command, reply=reply)
        return parse_reading(m.group(1), instrument=self._link.instrument, command=self.command)


class Dpm3(_Meter):
    """LoadCell on a Transducer Techniques DPM-3 (Laurel custom ASCII, 8-N-1).

    ``*<a>B1`` returns the reading, ``*<a>B2`` the peak, ``*<a>B3`` the valley: eight characters then CR,
    with an optional alarm/overload letter before the CR.

    CHECK: which letter means overload is configurable (``overload_letters``, default ``"O"``); other
    letters are treated as alarms, logged and kept in :attr:`last_flag`. Whether ``*<a>A1`` (command mode)
    is needed first depends on the meter's setup; it is sent once on first use without expecting a reply
    when ``command_mode`` is true.
    """

    model = "Transducer Techniques DPM-3"

    def __init__(self, transport: Transport, calibration: Calibration = Calibration(), *, address: int = 1,
                 overload_letters: str = "O", command_mode: bool = True, timeout_s: float | None = None) -> None:
        super().__init__(transport, calibration, timeout_s)
        self.address = address
        self.overload_letters = overload_letters
        self._need_command_mode = command_mode
        self.last_flag: str | None = None

    def _read(self, item: int) -> float:
        if self._need_command_mode:
            self._link.send(f"*{self.address}A1")
            self._need_command_mode = False
        command = f"*{self.address}B{item}"
        reply = self._link.query(command)
        flag = reply[8:] if len(reply) > 8 else ""
        field = reply[:8]
        if len(reply) < 8 or len(flag) > 1 or (flag and not flag.isalpha()):
            raise GarbledReplyError("expected 8 characters and an optional letter", instrument=self._link.instrument,
                                    command=command, reply=reply)
        if flag and flag.upper() in self.overload_letters.upper():
            raise MeterOverrange(f"meter flags overload '{flag}'", instrument=self._link.instrument,
                                 command=command, reply=reply)
        value = parse_reading(field, instrument=self._link.instrument, command=command, what="reading field")
        self.last_flag = flag or None
        if flag:
            log.warning("%s: alarm flag %r on %s", self._link.instrument, flag, command)
        return value

    def reading_units(self) -> float:
        return self._read(1)

    def peak_units(self) -> float:
        return self._read(2)

    def valley_units(self) -> float:
        return self._read(3)
