"""Typed errors shared by every part of labstand.

Messages must say what happened and what to do; the attributes keep the facts for programs.
"""

from __future__ import annotations


class LabstandError(Exception):
    """Base class of every error labstand raises on purpose."""


class ConfigError(LabstandError, ValueError):
    """A configuration value is wrong. Names the file, key, value and what is allowed."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None,
                 value: object = None, allowed: str | None = None) -> None:
        parts = []
        if file:
            parts.append(str(file))
        if key:
            parts.append(f"key '{key}'")
        where = ": ".join(parts)
        text = f"{where}: {message}" if where else message
        if value is not None:
            text += f" (got {value!r})"
        if allowed:
            text += f"; allowed: {allowed}"
        super().__init__(text)
        self.file, self.key, self.value, self.allowed = file, key, value, allowed
        self.reason = message  # what is wrong, without where (for an error that wraps this one)


class SafetyLimitError(LabstandError):
    """An output would exceed a safety limit. Raised before anything is energized."""


class InstrumentError(LabstandError):
    """An instrument reported an error or replied with something that cannot be understood."""

    def __init__(self, message: str, *, instrument: str | None = None, command: str | None = None,
                 reply: object = None) -> None:
        text = message
        if instrument:
            text = f"{instrument}: {text}"
        if command is not None:
            text += f" [command {command!r}]"
        if reply is not None:
            text += f" [reply {reply!r}]"
        super().__init__(text)
        self.instrument, self.command, self.reply = instrument, command, reply


class InstrumentTimeout(InstrumentError, TimeoutError):
    """An instrument did not answer in time."""


class TransportError(InstrumentError):
    """The link to an instrument failed (serial port, VISA session, NI-DAQmx): unplugged, refused, missing driver.

    Names the role and the port (or resource, or device) so the operator knows which cable or driver to check.

    Attributes
    ----------
    role : str or None
        The rig role (``"scan_stage"``), when known.
    port : str or None
        ``/dev/ttyUSB2``, a VISA resource string, an NI device name.
    operation : str or None
        What was being done (``"open"``, ``"write"``, ``"read"``).
    """

    def __init__(self, message: str, *, role: str | None = None, port: str | None = None,
                 operation: str | None = None) -> None:
        where = " ".join(p for p in (role or "", f"on {port}" if port else "") if p)
        said = not operation or message.lower().startswith(operation.lower())  # pyserial: "write failed: …"
        super().__init__(message if said else f"{operation} failed: {message}", instrument=where or None)
        self.role, self.port, self.operation = role, port, operation


class DataFormatError(LabstandError, ValueError):
    """A data file cannot be read: names the file, what was expected and what was found."""
