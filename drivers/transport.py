"""Byte transports the drivers talk through, injected so tests can replace them.

A transport moves bytes and logs them at DEBUG; it knows nothing of any instrument's language.
``read_until`` follows pyserial: on timeout it returns what arrived so far (possibly nothing), and
the driver decides whether that is a timeout or a partial reply.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from labstand.errors import InstrumentError

log = logging.getLogger(__name__)


@runtime_checkable
class Transport(Protocol):
    """A byte link to one instrument."""

    name: str

    def write(self, data: bytes) -> None:
        """Send ``data`` as is."""
        ...

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        """Bytes up to and including ``terminator``; fewer (maybe none) if ``timeout_s`` passed first."""
        ...

    def close(self) -> None: ...

    # Optional: ``reset_input()`` drops bytes that arrived unasked; LineLink calls it after a failed reply.


@runtime_checkable
class BinaryBlockTransport(Transport, Protocol):
    """A transport that can send an IEEE 488.2 definite-length binary block (VISA)."""

    def write_binary_values(self, command: str, values: Sequence[float], datatype: str = "f",
                            is_big_endian: bool = False, termination: str = "\n") -> None:
        """Send ``command`` followed by ``values`` as a ``#<n><len><bytes>`` block."""
        ...


class SerialTransport:
    """A pyserial port (or pyserial URL such as ``loop://``).

    Parameters
    ----------
    port : str
        ``COM3``, ``/dev/ttyUSB0``, ``loop://`` …
    baudrate, bytesize, parity, stopbits
        Framing, as pyserial takes them (parity ``"N"``, ``"E"``, ``"O"``…).
    timeout_s : float
        Default read timeout, s.
    """

    def __init__(self, port: str, *, baudrate: int = 9600, bytesize: int = 8, parity: str = "N",
                 stopbits: float = 1, timeout_s: float = 1.0) -> None:
        import serial  # imported here so that drivers without a serial port do not need pyserial at import

        self.name = port
        self._timeout_s = timeout_s
        try:
            self._port = serial.serial_for_url(port, baudrate=baudrate, bytesize=bytesize, parity=parity,
                                               stopbits=stopbits, timeout=timeout_s)
        except (serial.SerialException, ValueError) as exc:
            raise InstrumentError(f"cannot open serial port: {exc}; `labstand resources` lists the ports",
                                  instrument=port) from exc

    def write(self, data: bytes) -> None:
        log.debug("%s <- %r", self.name, data)
        self._port.write(data)
        self._port.flush()

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        self._port.timeout = self._timeout_s if timeout_s is None else timeout_s
        data = bytes(self._port.read_until(expected=terminator))
        log.debug("%s -> %r", self.name, data)
        return data

    def reset_input(self) -> None:
        """Drop bytes that arrived unasked (a stale reply from an earlier timeout)."""
        self._port.reset_input_buffer()

    def close(self) -> None:
        if self._port.is_open:
            self._port.close()


class VisaTransport:
    """A pyvisa message-based resource (USB, LAN, GPIB; also ``@sim`` resources).

    Parameters
    ----------
    resource : str
        VISA resource string.
    visa_library : str
        pyvisa backend spec: ``""`` (system VISA), ``"@py"`` (pyvisa-py), ``"path.yaml@sim"`` (pyvisa-sim).
    timeout_s : float
        Default I/O timeout, s.
    """

    def __init__(self, resource: str, *, visa_library: str = "", timeout_s: float = 5.0,
                 read_termination: str = "\n", write_termination: str = "\n") -> None:
        import pyvisa

        self.name = resource
        self._pyvisa = pyvisa
        self._rm = pyvisa.ResourceManager(visa_library)
        self._res: Any = self._rm.open_resource(resource, read_termination=read_termination,
                                                write_termination=write_termination)
        self._timeout_s = timeout_s
        self._res.timeout = int(timeout_s * 1000)

    def write(self, data: bytes) -> None:
        log.debug("%s <- %r", self.name, data)
        self._res.write_raw(data)

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        self._res.timeout = int(1000 * (self._timeout_s if timeout_s is None else timeout_s))
        chunks = b""
        try:
            # read_raw stops at the resource's termination character, which __init__ set.
            chunks = bytes(self._res.read_raw())
        except self._pyvisa.errors.VisaIOError as exc:
            # Same contract as pyserial: a timeout returns what arrived; the driver reports it.
            if exc.error_code != self._pyvisa.constants.StatusCode.error_timeout:
                raise
        log.debug("%s -> %r", self.name, chunks)
        return chunks

    def reset_input(self) -> None:
        """Device clear: empties the instrument's output queue, where a late reply (``*OPC?``) would wait."""
        try:
            self._res.clear()
        except NotImplementedError:  # pyvisa-sim and some pyvisa-py sessions have no device clear
            log.warning("%s: this VISA backend cannot device-clear; a late reply may remain queued", self.name)

    def write_binary_values(self, command: str, values: Sequence[float], datatype: str = "f",
                            is_big_endian: bool = False, termination: str = "\n") -> None:
        log.debug("%s <- %r + binary block of %d %s values", self.name, command, len(values), datatype)
        self._res.write_binary_values(command, values, datatype=datatype, is_big_endian=is_big_endian,
                                      termination=termination)

    def close(self) -> None:
        self._res.close()
        self._rm.close()
