"""Line-oriented command/reply logic shared by the ASCII drivers."""

from __future__ import annotations

import logging
import math

from labstand.drivers.transport import Transport
from labstand.errors import InstrumentError, InstrumentTimeout

log = logging.getLogger(__name__)


class PartialReplyError(InstrumentTimeout):
    """A reply started but its terminator never came."""


class GarbledReplyError(InstrumentError):
    """A complete reply that cannot be understood."""


def parse_reading(text: str, *, instrument: str, command: str, what: str = "reading") -> float:
    """A number from a reply: NaN, infinity, overflowing or non-numeric text is a :class:`GarbledReplyError`
    (``float()`` alone takes ``"nan"`` and ``"inf"``, which would flow into the data and the JSON output)."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise GarbledReplyError(f"{what} is not a number", instrument=instrument, command=command,
                                reply=text) from None
    if not math.isfinite(value):
        raise GarbledReplyError(f"{what} is not a finite number", instrument=instrument, command=command,
                                reply=text)
    return value


class LineLink:
    """Send a command line, read one reply line, with errors naming instrument, command and reply.

    Parameters
    ----------
    transport : Transport
        The byte link.
    instrument : str
        Name used in every error message (e.g. ``"Zaber stage on /dev/ttyUSB0"``).
    write_terminator, read_terminator : bytes
        Line ends in each direction.
    timeout_s : float or None
        Per-reply timeout (None: the transport's default).
    """

    def __init__(self, transport: Transport, instrument: str, *, write_terminator: bytes = b"\n",
                 read_terminator: bytes = b"\n", timeout_s: float | None = None) -> None:
        self.transport = transport
        self.instrument = instrument
        self.write_terminator = write_terminator
        self.read_terminator = read_terminator
        self.timeout_s = timeout_s
        self._stale = False

    def send(self, command: str) -> None:
        """Write one command line.

        After a timeout or a cut-off reply the rest of that reply may still arrive; it is discarded first
        (when the transport can), or it would be read as the reply to this command.
        """
        try:
            data = command.encode("ascii") + self.write_terminator
        except UnicodeEncodeError as exc:
            raise InstrumentError("command is not ASCII", instrument=self.instrument, command=command) from exc
        if self._stale:
            reset = getattr(self.transport, "reset_input", None)
            if callable(reset):
                log.debug("%s: discarding input left over from the failed reply", self.instrument)
                reset()
            self._stale = False
        self.transport.write(data)

    def read_line(self, command: str) -> str:
        """Read one reply line (terminator stripped) to ``command``."""
        raw = self.transport.read_until(self.read_terminator, self.timeout_s)
        if not raw or not raw.endswith(self.read_terminator):
            self._stale = True
        if not raw:
            raise InstrumentTimeout("no reply (check cable, port settings and address)",
                                    instrument=self.instrument, command=command, reply=raw)
        if not raw.endswith(self.read_terminator):
            raise PartialReplyError("reply cut off before its line end (timeout mid-reply or wrong framing)",
                                    instrument=self.instrument, command=command, reply=raw)
        try:
            text = raw[: -len(self.read_terminator)].decode("ascii")
        except UnicodeDecodeError as exc:
            raise GarbledReplyError("reply is not ASCII (wrong baud rate or framing?)",
                                    instrument=self.instrument, command=command, reply=raw) from exc
        return text.strip("\r\n")

    def query(self, command: str) -> str:
        """Send ``command`` and return its reply line."""
        self.send(command)
        return self.read_line(command)

    def close(self) -> None:
        self.transport.close()
