"""A scripted transport in the spirit of PyMeasure's ``expected_protocol``.

``ExpectedProtocol([(sent, reply), ...])``: each write must equal the next ``sent`` exactly, then its
``reply`` becomes readable (``None``: the instrument says nothing; ``TIMEOUT``: nothing arrives either, the
read times out; raw bytes without a terminator model a partial line; ``Late(on_time, rest)``: ``rest`` arrives
after the read timed out, and stays unread unless the driver discards it with ``reset_input``). An unexpected write, a write while
an earlier reply is still unread, and leftover pairs or unread bytes at :meth:`assert_done` all fail the
test. Failures are remembered, so a driver that swallows the AssertionError still fails at the end.
"""

from __future__ import annotations

from collections.abc import Sequence

from pyvisa.util import to_ieee_block

TIMEOUT = object()


class Late:
    """A reply that misses the read's timeout: the read gets what came in time, ``rest`` arrives after it."""

    def __init__(self, on_time: bytes, rest: bytes) -> None:
        self.on_time, self.rest = on_time, rest


class ExpectedProtocol:
    def __init__(self, exchanges: Sequence[tuple[bytes, object]], *, name: str = "FAKE::PORT") -> None:
        self.name = name
        self._pending = list(exchanges)
        self._buffer = b""
        self.failures: list[str] = []
        self.closed = False
        self.timeouts: list[float | None] = []
        self.resets = 0
        self._late = b""

    def _fail(self, msg: str) -> None:
        self.failures.append(msg)
        raise AssertionError(msg)

    def write(self, data: bytes) -> None:
        if not isinstance(data, bytes):
            self._fail(f"write of {type(data).__name__}, not bytes: {data!r}")
        if self._buffer:
            self._fail(f"wrote {data!r} while the reply {self._buffer!r} was still unread")
        if not self._pending:
            self._fail(f"unexpected write {data!r}: no more exchanges expected")
        sent, reply = self._pending.pop(0)
        if data != sent:
            self._fail(f"expected write {sent!r}, got {data!r}")
        if isinstance(reply, Late):
            self._buffer += reply.on_time
            self._late = reply.rest
        elif reply is not None and reply is not TIMEOUT:
            self._buffer += reply  # type: ignore[operator]

    def read_until(self, terminator: bytes, timeout_s: float | None = None) -> bytes:
        self.timeouts.append(timeout_s)
        idx = self._buffer.find(terminator)
        if idx < 0:
            # timed out: whatever was late lands in the buffer now, unread, as on a real port
            out, self._buffer, self._late = self._buffer, self._late, b""
            return out
        out, self._buffer = self._buffer[: idx + len(terminator)], self._buffer[idx + len(terminator):]
        return out

    def write_binary_values(self, command: str, values: Sequence[float], datatype: str = "f",
                            is_big_endian: bool = False, termination: str = "\n") -> None:
        # The same block encoding pyvisa uses, so the bytes asserted are the bytes a VISA link would send.
        block = to_ieee_block(values, datatype, is_big_endian)
        self.write(command.encode("ascii") + bytes(block) + termination.encode("ascii"))

    def reset_input(self) -> None:
        self.resets += 1
        self._buffer = b""

    def close(self) -> None:
        self.closed = True

    def assert_done(self) -> None:
        assert not self.failures, self.failures
        assert not self._pending, f"expected exchanges never happened: {self._pending}"
        assert not self._buffer, f"reply bytes never read: {self._buffer!r}"
