"""Zaber linear stage over the Zaber ASCII protocol (serial, 115200 8-N-1) as a ScanStage.

Commands ``/<device> <axis> [<id>] <command> [data][:CC]`` (LF); replies
``@<dd> <axis> [<id>] <OK|RJ> <BUSY|IDLE> <flag> <data>[:CC]`` (CR LF). ``#`` info lines and ``!`` alerts
are logged and skipped. Motion commands return at once; the driver polls ``get pos`` until IDLE.

Positions cross the boundary as strip coordinates in metres through a :class:`StageCalibration`.

CHECK: the microstep size depends on the stage model (``microstep_m``); identity uses ``get deviceid`` and
``get version`` (device-level); the number of AGAIN retries is configurable.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from labstand.drivers._lines import GarbledReplyError, LineLink
from labstand.drivers.transport import Transport
from labstand.errors import InstrumentError, InstrumentTimeout, SafetyLimitError
from labstand.hal.base import InstrumentBase

log = logging.getLogger(__name__)

_REPLY = re.compile(r"^@(\d{2}) (\d+)(?: (\d{1,2}))? (OK|RJ) (BUSY|IDLE) (\S\S)(?: (.*?))?(?::([0-9A-Fa-f]{2}))?$")

FLAG_MEANINGS = {"WR": "no reference position", "WH": "not homed", "NI": "movement interrupted",
                 "FS": "stalled", "FH": "hardware emergency stop", "--": "none"}
_FAULT_FLAGS = ("FS", "FH", "NI")
_UNHOMED_FLAGS = ("WR", "WH")


def checksum(body: str) -> str:
    """Zaber ASCII checksum of the text after '/' or '@': two's complement of the byte sum, two hex digits."""
    total = sum(body.encode("ascii")) & 0xFF
    return f"{((total ^ 0xFF) + 1) & 0xFF:02X}"


class ZaberRejected(InstrumentError):
    """The device replied RJ; ``reason`` holds BADDATA, BADCOMMAND, …"""

    def __init__(self, message: str, *, reason: str, **kw: Any) -> None:
        super().__init__(message, **kw)
        self.reason = reason


class ZaberFault(InstrumentError):
    """A warning flag that makes the position untrustworthy (stalled, E-stop, interrupted, not homed)."""

    def __init__(self, message: str, *, flag: str, **kw: Any) -> None:
        super().__init__(message, **kw)
        self.flag = flag


@dataclass(frozen=True)
class Reply:
    device: int
    axis: int
    message_id: int | None
    status: str
    busy: bool
    flag: str
    data: str


@dataclass(frozen=True)
class StageCalibration:
    """Stage microsteps ↔ strip coordinate: ``x_m = x_at_zero_m + direction · steps · microstep_m``.

    Attributes
    ----------
    microstep_m : float
        Travel per microstep, m (CHECK: stage-model dependent).
    x_at_zero_m : float
        Strip coordinate of stage position 0, m.
    direction : int
        +1 if stage travel increases x, −1 otherwise.
    """

    microstep_m: float
    x_at_zero_m: float = 0.0
    direction: int = 1

    def to_steps(self, x_m: float) -> int:
        return int(round((x_m - self.x_at_zero_m) / (self.direction * self.microstep_m)))

    def to_x_m(self, steps: int) -> float:
        return self.x_at_zero_m + self.direction * steps * self.microstep_m


class ZaberStage(InstrumentBase):
    """ScanStage on one axis of a Zaber device.

    Parameters
    ----------
    transport : Transport
        Serial link.
    calibration : StageCalibration
        Steps ↔ strip metres.
    limits_m : (float, float)
        Allowed strip coordinates, m; moves outside raise SafetyLimitError before anything is sent.
    device, axis : int
        Zaber address and axis number.
    use_checksum, use_message_ids : bool
        Append ``:CC`` to commands (and verify replies'); number messages and check reply ids.
    poll_interval_s, move_timeout_s : float
        Polling period and the longest a move may take, s.
    sleep, clock : callables
        Injected so tests run without waiting (defaults ``time.sleep``, ``time.monotonic``).
    """

    def __init__(self, transport: Transport, calibration: StageCalibration, limits_m: tuple[float, float], *,
                 device: int = 1, axis: int = 1, use_checksum: bool = False, use_message_ids: bool = False,
                 again_retries: int = 3, poll_interval_s: float = 0.05, move_timeout_s: float = 60.0,
                 timeout_s: float | None = None, sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not limits_m[0] < limits_m[1]:
            raise ValueError(f"limits_m must be (low, high) with low < high, got {limits_m}")
        self.calibration = calibration
        self._limits = (float(limits_m[0]), float(limits_m[1]))
        self.device, self.axis = device, axis
        self.use_checksum, self.use_message_ids = use_checksum, use_message_ids
        self.again_retries = again_retries
        self.poll_interval_s, self.move_timeout_s = poll_interval_s, move_timeout_s
        self._sleep, self._clock = sleep, clock
        self._next_id = 0
        self._link = LineLink(transport, f"Zaber device {device} axis {axis} at {transport.name}",
                              write_terminator=b"\n", read_terminator=b"\n", timeout_s=timeout_s)

    # -- protocol --------------------------------------------------------------------------------
    def _format(self, command: str, axis: int | None) -> tuple[str, int | None]:
        parts = [str(self.device)]
        if axis is not None:
            parts.append(str(axis))
        msg_id = None
        if self.use_message_ids:
            if axis is None:
                parts.append("0")
            msg_id = self._next_id
            self._next_id = (self._next_id + 1) % 100
            parts.append(str(msg_id))
        parts.append(command)
        body = " ".join(parts)
        if self.use_checksum:
            body += ":" + checksum(body)
        return "/" + body, msg_id

    def _parse(self, line: str, command: str) -> Reply:
        m = _REPLY.match(line)
        if not m:
            raise GarbledReplyError("reply is not '@dd axis OK|RJ BUSY|IDLE flag data'",
                                    instrument=self._link.instrument, command=command, reply=line)
        if m.group(8) is not None:
            body = line[1:line.rindex(":")]
            if checksum(body) != m.group(8).upper():
                raise GarbledReplyError(f"reply checksum {m.group(8)} wrong (expected {checksum(body)})",
                                        instrument=self._link.instrument, command=command, reply=line)
        return Reply(device=int(m.group(1)), axis=int(m.group(2)),
                     message_id=int(m.group(3)) if m.group(3) is not None else None, status=m.group(4),
                     busy=m.group(5) == "BUSY", flag=m.group(6), data=(m.group(7) or "").strip())

    def _request(self, command: str, *, device_level: bool = False) -> Reply:
        use_axis = None if device_level else self.axis
        for attempt in range(self.again_retries + 1):
            line, msg_id = self._format(command, use_axis)
            self._link.send(line)
            reply = self._read_reply(line, msg_id)
            if reply.status == "RJ" and reply.data == "AGAIN" and attempt < self.again_retries:
                log.info("%s: %s rejected with AGAIN, retrying", self._link.instrument, line)
                continue
            if reply.status == "RJ":
                raise ZaberRejected(f"command rejected: {reply.data}", reason=reply.data,
                                    instrument=self._link.instrument, command=line, reply=reply.data)
            return reply
        raise AssertionError("unreachable")  # pragma: no cover

    def _read_reply(self, line: str, msg_id: int | None) -> Reply:
        for _ in range(32):
            text = self._link.read_line(line)
            if text.startswith("#"):
                log.debug("%s info: %s", self._link.instrument, text)
                continue
            if text.startswith("!"):
                log.warning("%s alert: %s", self._link.instrument, text)
                continue
            reply = self._parse(text, line)
            if reply.device != self.device or (msg_id is not None and reply.message_id != msg_id):
                raise GarbledReplyError("reply from another device or to another message",
                                        instrument=self._link.instrument, command=line, reply=text)
            return reply
        raise GarbledReplyError("no '@' reply among 32 lines", instrument=self._link.instrument, command=line)

    def _check_flag(self, reply: Reply, command: str, *, allow_unhomed: bool = False) -> None:
        if reply.flag in _FAULT_FLAGS or (reply.flag in _UNHOMED_FLAGS and not allow_unhomed):
            raise ZaberFault(f"warning flag {reply.flag} ({FLAG_MEANINGS[reply.flag]})"
                             + ("; run home() first" if reply.flag in _UNHOMED_FLAGS else ""),
                             flag=reply.flag, instrument=self._link.instrument, command=command,
                             reply=reply.flag)

    def _steps(self, reply: Reply, command: str) -> int:
        try:
            steps = int(reply.data)
        except ValueError:
            raise GarbledReplyError("position is not an integer", instrument=self._link.instrument,
                                    command=command, reply=reply.data) from None
        if abs(steps) >= 2 ** 31:  # Zaber positions are 32-bit: a longer number is a garbled reply
            raise GarbledReplyError("position is out of the 32-bit range", instrument=self._link.instrument,
                                    command=command, reply=reply.data)
        return steps

    def _wait_idle(self, command: str) -> Reply:
        deadline = self._clock() + self.move_timeout_s
        while True:
            reply = self._request("get pos")
            if not reply.busy:
                return reply
            if reply.flag in ("FS", "FH"):
                self._check_flag(reply, command)
            if self._clock() > deadline:
                self.stop()
                raise InstrumentTimeout(f"still moving after {self.move_timeout_s} s; stopped",
                                        instrument=self._link.instrument, command=command)
            self._sleep(self.poll_interval_s)

    # -- ScanStage -------------------------------------------------------------------------------
    @property
    def limits_m(self) -> tuple[float, float]:
        return self._limits

    def identify(self) -> str:
        dev = self._request("get deviceid", device_level=True).data
        version = self._request("get version", device_level=True).data
        return f"Zaber device {self.device} (device id {dev}, firmware {version}) at {self._link.transport.name}"

    def read_state(self) -> dict[str, Any]:
        reply = self._request("get pos")
        steps = self._steps(reply, "get pos")
        return {"position_steps": steps, "x_m": self.calibration.to_x_m(steps), "busy": reply.busy,
                "flag": reply.flag, "flag_meaning": FLAG_MEANINGS.get(reply.flag, "unknown")}

    def home(self) -> None:
        reply = self._request("home")
        self._check_flag(reply, "home", allow_unhomed=True)
        self._check_flag(self._wait_idle("home"), "home")

    def move_to(self, x_m: float) -> None:
        lo, hi = self._limits
        if not lo <= x_m <= hi:
            raise SafetyLimitError(f"x = {x_m:.6g} m is outside the stage limits [{lo:.6g}, {hi:.6g}] m; "
                                   "nothing was moved")
        steps = self.calibration.to_steps(x_m)
        command = f"move abs {steps}"
        self._check_flag(self._request(command), command)
        final = self._wait_idle(command)
        self._check_flag(final, command)
        got = self._steps(final, "get pos")
        if got != steps:
            raise InstrumentError(f"stage stopped at {got} microsteps instead of {steps}",
                                  instrument=self._link.instrument, command=command, reply=final.data)

    def position_m(self) -> float:
        return self.calibration.to_x_m(self._steps(self._request("get pos"), "get pos"))

    def is_busy(self) -> bool:
        return self._request("get pos").busy

    def stop(self) -> None:
        self._request("stop")

    def safe_state(self) -> None:
        self.stop()

    def close(self) -> None:
        self._link.close()
