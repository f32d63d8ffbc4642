"""Byte transports the drivers talk through, injected so tests can replace them.

A transport moves bytes and logs them at DEBUG; it knows nothing of any instrument's language.
``read_until`` follows pyserial: on timeout it returns what arrived so far (possibly nothing), and
the driver decides whether that is a timeout or a partial reply.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from labstand.errors import TransportError
from labstand.rig.schema import check_serial_url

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


def _serial_failures() -> tuple[type[BaseException], ...]:
    """What pyserial raises when a port is missing, unplugged or cannot take the framing."""
    import serial

    failures: list[type[BaseException]] = [serial.SerialException, OSError, ValueError]
    try:  # an unsupported framing on a POSIX port surfaces as termios.error, which is not an OSError
        import termios

        failures.append(termios.error)
    except ImportError:  # pragma: no cover - Windows
        pass
    return tuple(failures)


class SerialTransport:
    """A pyserial port (or, with ``allow_url``, a pyserial URL such as ``loop://``).

    Every failure of the port (missing, unplugged, framing it cannot do) is a :class:`TransportError`
    naming the role and the port.

    Parameters
    ----------
    port : str
        ``COM3``, ``/dev/ttyUSB0``; ``loop://`` … only with ``allow_url``.
    baudrate, bytesize, parity, stopbits
        Framing, as pyserial takes them (parity ``"N"``, ``"E"``, ``"O"``…).
    timeout_s : float
        Default read timeout, s.
    role : str, optional
        The rig role, named in errors.
    allow_url : bool
        Accept a pyserial URL handler (the rig file said so explicitly).
    """

    def __init__(self, port: str, *, baudrate: int = 9600, bytesize: int = 8, parity: str = "N",
                 stopbits: float = 1, timeout_s: float = 1.0, role: str | None = None,
                 allow_url: bool = False) -> None:
        import serial  # imported here so that drivers without a serial port do not need pyserial at import

        self.name = port
        self.role = role
        self._timeout_s = timeout_s
        self._failures = _serial_failures()
        refused = check_serial_url(port, allow_url=allow_url)
        if refused is not None:
            raise TransportError(f"port {port!r} {refused}", role=role, port=port, operation="open")
        try:
            self._port = serial.serial_for_url(port, baudrate=baudrate, bytesize=bytesize, parity=parity,
                                               stopbits=stopbits, timeout=timeout_s)
        except self._failures as exc:
            raise TransportError(f"cannot open the serial port ({exc}); check the cable and the port name "
                                 "(`labstand resources` lists the ports)", role=role, port=port,
                                 operation="open") from exc

    def _failed(self, operation: str, exc: BaseException) -> TransportError:
        return TransportError(f"{exc} (unplugged, or the port was taken?)", role=self.role, port=self.name,
                              operation=operation)

    def write(self, data: bytes) -> None:
        log.debug("%s <- %r", self.name, data)
        try:
            self._port.write(data)
            self._port.flush()
        except self._failures as exc:
            raise self._failed("write", exc) from exc

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        try:
            self._port.timeout = self._timeout_s if timeout_s is None else timeout_s
            data = bytes(self._port.read_until(expected=terminator))
        except self._failures as exc:
            raise self._failed("read", exc) from exc
        log.debug("%s -> %r", self.name, data)
        return data

    def reset_input(self) -> None:
        """Drop bytes that arrived unasked (a stale reply from an earlier timeout)."""
        try:
            self._port.reset_input_buffer()
        except self._failures as exc:
            raise self._failed("reset input", exc) from exc

    def close(self) -> None:
        try:
            if self._port.is_open:
                self._port.close()
        except self._failures as exc:
            raise self._failed("close", exc) from exc


class VisaTransport:
    """A pyvisa message-based resource (USB, LAN, GPIB; also ``@sim`` resources).

    Every VISA failure other than a read timeout (no VISA library, resource absent, I/O error) is a
    :class:`TransportError` naming the role and the resource.

    Parameters
    ----------
    resource : str
        VISA resource string.
    visa_library : str
        pyvisa backend spec: ``""`` (system VISA), ``"@py"`` (pyvisa-py), ``"path.yaml@sim"`` (pyvisa-sim).
        The rig loader allows only known implementations unless the command line names another.
    timeout_s : float
        Default I/O timeout, s.
    role : str, optional
        The rig role, named in errors.
    """

    def __init__(self, resource: str, *, visa_library: str = "", timeout_s: float = 5.0,
                 read_termination: str = "\n", write_termination: str = "\n", role: str | None = None) -> None:
        import pyvisa

        self.name = resource
        self.role = role
        self._pyvisa = pyvisa
        # pyvisa raises ValueError/OSError when no VISA library is found, its own Error for I/O faults
        self._failures = (pyvisa.errors.Error, ValueError, OSError)
        self._timeout_s = timeout_s
        self._rm: Any = None
        try:
            self._rm = pyvisa.ResourceManager(visa_library)
            self._res: Any = self._rm.open_resource(resource, read_termination=read_termination,
                                                    write_termination=write_termination)
            self._res.timeout = int(timeout_s * 1000)
        except self._failures as exc:
            if self._rm is not None:
                self._rm.close()
            hint = ("install NI-VISA or Keysight IO Libraries, or pyvisa-py with visa_library = \"@py\""
                    if self._rm is None else "check the cable and the resource string (`labstand resources`)")
            raise TransportError(f"cannot open the VISA resource ({exc}); {hint}", role=role, port=resource,
                                 operation="open") from exc

    def _failed(self, operation: str, exc: BaseException) -> TransportError:
        return TransportError(str(exc), role=self.role, port=self.name, operation=operation)

    def write(self, data: bytes) -> None:
        log.debug("%s <- %r", self.name, data)
        try:
            self._res.write_raw(data)
        except self._failures as exc:
            raise self._failed("write", exc) from exc

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        chunks = b""
        try:
            self._res.timeout = int(1000 * (self._timeout_s if timeout_s is None else timeout_s))
            # read_raw stops at the resource's termination character, which __init__ set.
            chunks = bytes(self._res.read_raw())
        except self._pyvisa.errors.VisaIOError as exc:
            # Same contract as pyserial: a timeout returns what arrived; the driver reports it.
            if exc.error_code != self._pyvisa.constants.StatusCode.error_timeout:
                raise self._failed("read", exc) from exc
        except self._failures as exc:
            raise self._failed("read", exc) from exc
        log.debug("%s -> %r", self.name, chunks)
        return chunks

    def reset_input(self) -> None:
        """Device clear: empties the instrument's output queue, where a late reply (``*OPC?``) would wait."""
        try:
            self._res.clear()
        except NotImplementedError:  # pyvisa-sim and some pyvisa-py sessions have no device clear
            log.warning("%s: this VISA backend cannot device-clear; a late reply may remain queued", self.name)
        except self._failures as exc:
            raise self._failed("device clear", exc) from exc

    def write_binary_values(self, command: str, values: Sequence[float], datatype: str = "f",
                            is_big_endian: bool = False, termination: str = "\n") -> None:
        log.debug("%s <- %r + binary block of %d %s values", self.name, command, len(values), datatype)
        try:
            self._res.write_binary_values(command, values, datatype=datatype, is_big_endian=is_big_endian,
                                          termination=termination)
        except self._failures as exc:
            raise self._failed("write", exc) from exc

    def close(self) -> None:
        try:
            self._res.close()
        except self._failures as exc:
            raise self._failed("close", exc) from exc
        finally:
            self._rm.close()
