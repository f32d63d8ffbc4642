"""Polytec vibrometer controllers over RS-232: OFV-3001 (short commands) and OFV-5000 (Get/Set lines).

Sensitivities cross the boundary in m/s per V (SI); the controllers speak mm/s/V.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from typing import Any

from labstand.drivers._lines import GarbledReplyError, LineLink, parse_reading
from labstand.drivers.transport import Transport
from labstand.errors import InstrumentError
from labstand.hal.base import InstrumentBase

log = logging.getLogger(__name__)

#: OFV-3001 velocity range number → mm/s/V, per decoder (PROTOCOLS.md).
OFV3001_DECODERS: Mapping[str, Mapping[int, float]] = {
    "OVD-01": {1: 5.0, 2: 25.0, 3: 125.0, 4: 1000.0, 5: 1.0},
    "OVD-02": {6: 5.0, 7: 25.0, 8: 125.0, 9: 1000.0},
}
_VELO = re.compile(r"^\s*(?:VELO)?\s*(\d)\s*$")
_RANGE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(mm|um|µm|m)/s/V\s*$")
_UNIT_M = {"mm": 1e-3, "um": 1e-6, "µm": 1e-6, "m": 1.0}


class CommandRejected(InstrumentError):
    """The OFV-5000 answered with an error line."""


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b))


class Ofv3001(InstrumentBase):
    """VibrometerChannel on a Polytec OFV-3001 controller.

    ``VELOn`` sets the velocity range and gets no reply; the controller silently ignores an invalid
    setting, so every set is read back with ``VELO?``. ``OVR`` returns 0/1.

    Parameters
    ----------
    transport : Transport
        Serial link (CHECK: baud rate and framing are configurable; LF-terminated lines).
    decoder : str
        Installed decoder, a key of :data:`OFV3001_DECODERS` (its range table).
    low_pass : str
        The velocity low-pass setting (3rd-order Bessel), recorded in the state for the metadata.
    """

    def __init__(self, transport: Transport, *, decoder: str = "OVD-01", low_pass: str = "unknown",
                 timeout_s: float | None = None) -> None:
        if decoder not in OFV3001_DECODERS:
            raise ValueError(f"decoder {decoder!r} unknown; known: {sorted(OFV3001_DECODERS)}")
        self.decoder = decoder
        self.low_pass = low_pass
        self._table = dict(OFV3001_DECODERS[decoder])
        self._link = LineLink(transport, f"Polytec OFV-3001 at {transport.name}", timeout_s=timeout_s)

    def _range_number(self) -> int:
        reply = self._link.query("VELO?")
        m = _VELO.match(reply)
        if not m:
            raise GarbledReplyError("VELO? reply is not a range number", instrument=self._link.instrument,
                                    command="VELO?", reply=reply)
        n = int(m.group(1))
        if n not in self._table:
            raise InstrumentError(f"controller reports range {n}, which decoder {self.decoder} does not have "
                                  f"(its ranges: {sorted(self._table)}); check the decoder setting",
                                  instrument=self._link.instrument, command="VELO?", reply=reply)
        return n

    def identify(self) -> str:
        n = self._range_number()
        return f"Polytec OFV-3001 at {self._link.transport.name} (decoder {self.decoder}, range {n})"

    def read_state(self) -> dict[str, Any]:
        return {"range_m_s_per_V": self.get_range(), "overrange": self.overrange(), "decoder": self.decoder,
                "low_pass": self.low_pass}

    def available_ranges(self) -> tuple[float, ...]:
        return tuple(sorted(v * 1e-3 for v in self._table.values()))

    def get_range(self) -> float:
        return self._table[self._range_number()] * 1e-3

    def set_range(self, sensitivity_m_s_per_V: float) -> float:
        wanted = [n for n, v in self._table.items() if _close(v * 1e-3, sensitivity_m_s_per_V)]
        if not wanted:
            raise InstrumentError(f"no range of {sensitivity_m_s_per_V * 1e3:g} mm/s/V on decoder {self.decoder}; "
                                  f"available: {[v for v in sorted(self._table.values())]} mm/s/V",
                                  instrument=self._link.instrument)
        command = f"VELO{wanted[0]}"
        self._link.send(command)
        got = self._range_number()
        if got != wanted[0]:
            raise InstrumentError(f"controller ignored {command}: read back range {got}",
                                  instrument=self._link.instrument, command=command, reply=got)
        return self._table[got] * 1e-3

    def overrange(self) -> bool:
        reply = self._link.query("OVR")
        if reply.strip() not in ("0", "1"):
            raise GarbledReplyError("OVR reply is not 0 or 1", instrument=self._link.instrument, command="OVR",
                                    reply=reply)
        return reply.strip() == "1"

    def signal_level(self) -> float | None:
        return None

    def safe_state(self) -> None:
        """A vibrometer drives nothing: no action."""

    def close(self) -> None:
        self._link.close()


class Ofv5000(InstrumentBase):
    """VibrometerChannel on a Polytec OFV-5000 controller (``Get|Set|GetDevInfo,<Class>,<i>,<Attr>[,<v>]``).

    The decoder's ranges are discovered with ``GetDevInfo,VeloDec,<i>,Range``, never hard-coded.
    Every line gets a one-line reply; ``Set`` is read back with ``Get``.

    CHECK: the format of the GetDevInfo list (separators) and of error replies (taken as lines starting with
    ``Error``) are not confirmed; ``list_separators`` and ``error_prefix`` are configurable. The controller
    has no documented over-range query, so :meth:`overrange` returns None.
    """

    def __init__(self, transport: Transport, *, decoder_index: int = 0, filter_index: int = 0,
                 list_separators: str = ",;", error_prefix: str = "error", timeout_s: float | None = None) -> None:
        self.decoder_index = decoder_index
        # the velocity filters are their own device class (VeloFilter), not numbered by decoder
        self.filter_index = filter_index
        self._separators = list_separators
        self._error_prefix = error_prefix.lower()
        self._link = LineLink(transport, f"Polytec OFV-5000 at {transport.name}", timeout_s=timeout_s)
        self._ranges: dict[float, str] | None = None

    def _ask(self, line: str) -> str:
        reply = self._link.query(line)
        if reply.strip().lower().startswith(self._error_prefix):
            raise CommandRejected("controller rejected the command", instrument=self._link.instrument,
                                  command=line, reply=reply)
        return reply.strip()

    def _parse_range(self, text: str, command: str) -> float:
        m = _RANGE.match(text)
        if not m:
            raise GarbledReplyError("not a range like '25mm/s/V'", instrument=self._link.instrument,
                                    command=command, reply=text)
        value = parse_reading(m.group(1), instrument=self._link.instrument, command=command, what="range")
        if value <= 0:
            raise GarbledReplyError("range is not positive", instrument=self._link.instrument, command=command,
                                    reply=text)
        return value * _UNIT_M[m.group(2)]

    def _discover(self) -> dict[float, str]:
        if self._ranges is None:
            command = f"GetDevInfo,VeloDec,{self.decoder_index},Range"
            reply = self._ask(command)
            items = [s for s in re.split(f"[{re.escape(self._separators)}]", reply) if s.strip()]
            if not items:
                raise GarbledReplyError("decoder offers no ranges", instrument=self._link.instrument,
                                        command=command, reply=reply)
            self._ranges = {self._parse_range(s, command): s.strip() for s in items}
        return self._ranges

    def discover_decoders(self, max_index: int = 4) -> dict[int, str]:
        """Installed velocity decoders, index → name, asking ``GetDevInfo,VeloDec,<i>,Name`` for i = 0, 1, …
        until the controller rejects an index (or ``max_index`` is reached)."""
        found: dict[int, str] = {}
        for i in range(max_index + 1):
            try:
                found[i] = self._ask(f"GetDevInfo,VeloDec,{i},Name")
            except CommandRejected:
                break
        return found

    def identify(self) -> str:
        name = self._ask(f"GetDevInfo,VeloDec,{self.decoder_index},Name")
        return f"Polytec OFV-5000 at {self._link.transport.name}, velocity decoder {self.decoder_index}: {name}"

    def read_state(self) -> dict[str, Any]:
        return {"range_m_s_per_V": self.get_range(), "signal_level": self.signal_level(),
                "decoder_index": self.decoder_index, "available_ranges_m_s_per_V": list(self.available_ranges())}

    def available_ranges(self) -> tuple[float, ...]:
        return tuple(sorted(self._discover()))

    def get_range(self) -> float:
        command = f"Get,VeloDec,{self.decoder_index},Range"
        return self._parse_range(self._ask(command), command)

    def set_range(self, sensitivity_m_s_per_V: float) -> float:
        ranges = self._discover()
        match = [text for value, text in ranges.items() if _close(value, sensitivity_m_s_per_V)]
        if not match:
            raise InstrumentError(f"decoder {self.decoder_index} has no {sensitivity_m_s_per_V * 1e3:g} mm/s/V "
                                  f"range; it offers {list(ranges.values())}", instrument=self._link.instrument)
        command = f"Set,VeloDec,{self.decoder_index},Range,{match[0]}"
        self._ask(command)
        got = self.get_range()
        if not _close(got, sensitivity_m_s_per_V):
            raise InstrumentError(f"controller did not take the range: read back {got * 1e3:g} mm/s/V",
                                  instrument=self._link.instrument, command=command, reply=got)
        return got

    def overrange(self) -> bool | None:
        return None

    def signal_level(self) -> float | None:
        command = "Get,SignalLevel,0,Value"
        return parse_reading(self._ask(command), instrument=self._link.instrument, command=command,
                             what="signal level")

    def set_low_pass(self, setting: str) -> None:
        """``Set,VeloFilter,<filter_index>,LowPassRange,<setting>`` (e.g. ``"20 kHz"``)."""
        self._ask(f"Set,VeloFilter,{self.filter_index},LowPassRange,{setting}")

    def safe_state(self) -> None:
        """A vibrometer drives nothing: no action."""

    def close(self) -> None:
        self._link.close()

