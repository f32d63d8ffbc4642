"""Keysight 33500B-class arbitrary waveform generator as a ChirpSource (SCPI over VISA).

The chirp is uploaded as float32 samples normalized to ±1 (``FORM:BORD SWAP``, little-endian block via
``write_binary_values``); its amplitude is set with ``SOUR<n>:VOLT`` as peak-to-peak into a high-impedance
load (``OUTP<n>:LOAD INF``, the Trek input). One burst fires on ``*TRG`` (bus trigger); ``OUTP:TRIG ON``
gives a pulse at burst start that can start the DAQ. After every step ``SYST:ERR?`` is read until
``+0,"No error"`` and any queued error becomes a :class:`ScpiError` naming the command.

CHECK: the arb name, channel number, idle level behaviour and the maximum arb length depend on the
model and its options; ``channel``, ``arb_name``, ``max_points`` and ``max_amplitude_V`` are configurable.
"""

from __future__ import annotations

import logging
import re
from typing import Any

import numpy as np

from labstand.drivers._lines import GarbledReplyError, LineLink, parse_reading
from labstand.drivers.transport import BinaryBlockTransport
from labstand.errors import InstrumentError, SafetyLimitError
from labstand.hal.base import InstrumentBase
from labstand.hal.safety import check_source_waveform

log = logging.getLogger(__name__)

_ERR = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$')
_MAX_ERRORS = 64


class ScpiError(InstrumentError):
    """The instrument's error queue held errors after a command. ``errors`` lists (code, text)."""

    def __init__(self, message: str, *, errors: list[tuple[int, str]], **kw: Any) -> None:
        super().__init__(message, **kw)
        self.errors = errors


class Keysight33500B(InstrumentBase):
    """ChirpSource on a Keysight 33500B/33600A-class generator.

    Parameters
    ----------
    transport : BinaryBlockTransport
        VISA-like link (``VisaTransport`` or a test fake).
    channel : int
        Output channel, 1 or 2.
    arb_name : str
        Name of the arb in volatile memory (CHECK: ≤ 12 characters, letters first).
    max_amplitude_V : float
        Largest peak the source may output into the amplifier input, V (a second guard besides the budget).
    max_points : int
        Largest arb length the instrument accepts (CHECK: 1 M points standard, more with options).
    timeout_s : float
        Reply timeout, s.
    """

    def __init__(self, transport: BinaryBlockTransport, *, channel: int = 1, arb_name: str = "chirp",
                 max_amplitude_V: float = 5.0, max_points: int = 1_000_000, timeout_s: float = 5.0) -> None:
        self.transport = transport
        self.channel = channel
        self.arb_name = arb_name
        self.max_amplitude_V = max_amplitude_V
        self.max_points = max_points
        self._link = LineLink(transport, f"Keysight 33500B at {transport.name}", timeout_s=timeout_s)
        self._loaded: tuple[int, float, float] | None = None
        self._closed = False

    # -- SCPI plumbing -------------------------------------------------------------------------------
    def _drain_errors(self, command: str) -> None:
        errors: list[tuple[int, str]] = []
        for _ in range(_MAX_ERRORS):
            reply = self._link.query("SYST:ERR?")
            m = _ERR.match(reply)
            if not m:
                raise GarbledReplyError("SYST:ERR? reply is not '<code>,\"<text>\"'",
                                        instrument=self._link.instrument, command=command, reply=reply)
            code = int(m.group(1))
            if code == 0:
                break
            errors.append((code, m.group(2)))
        else:
            raise InstrumentError(f"error queue did not empty after {_MAX_ERRORS} reads",
                                  instrument=self._link.instrument, command=command)
        if errors:
            text = "; ".join(f"{c},{t}" for c, t in errors)
            raise ScpiError(f"instrument reported {text}", errors=errors, instrument=self._link.instrument,
                            command=command)

    def _write(self, command: str) -> None:
        self._link.send(command)
        self._drain_errors(command)

    def _query(self, command: str) -> str:
        reply = self._link.query(command)
        self._drain_errors(command)
        return reply

    # -- Instrument ----------------------------------------------------------------------------------
    def identify(self) -> str:
        return self._query("*IDN?")

    def read_state(self) -> dict[str, Any]:
        ch = self.channel

        def number(command: str, what: str) -> float:
            return parse_reading(self._query(command), instrument=self._link.instrument, command=command, what=what)

        return {
            "function": self._query(f"SOUR{ch}:FUNC?"),
            "amplitude_Vpp": number(f"SOUR{ch}:VOLT?", "amplitude"),
            "offset_V": number(f"SOUR{ch}:VOLT:OFFS?", "offset"),
            "output_on": self._query(f"OUTP{ch}?").strip() in ("1", "ON"),
        }

    def safe_state(self) -> None:
        """Abort any burst, output DC 0 V, switch the output off.

        Every step is attempted even if an earlier one fails (the output must still go off); the first
        failure is raised afterwards.
        """
        ch = self.channel
        first: InstrumentError | None = None
        for command in ("ABOR", f"SOUR{ch}:FUNC DC", f"SOUR{ch}:VOLT:OFFS 0", f"OUTP{ch} OFF"):
            try:
                self._write(command)
            except InstrumentError as exc:
                log.error("%s: %s failed while going safe: %s", self._link.instrument, command, exc)
                first = first or exc
        if first is not None:
            raise first

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._link.close()

    # -- ChirpSource ---------------------------------------------------------------------------------
    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        u = np.asarray(samples_V, dtype=float)
        if u.ndim != 1 or u.size < 8 or u.size > self.max_points:
            raise SafetyLimitError(f"arb must be 1-D with 8…{self.max_points} points, got shape {u.shape}")
        peak = float(np.max(np.abs(u)))
        if peak == 0:
            raise SafetyLimitError("arb is all zeros: nothing to scale to the ±1 arb range")
        # The generator idles at the first point and holds the last: both must be 0 V to well within the peak.
        u = check_source_waveform(u, fs_Hz, max_amplitude_V=self.max_amplitude_V, source="source",
                                  zero_tolerance_V=min(1e-3, 1e-3 * peak))
        ch = self.channel
        self._write(f"SOUR{ch}:DATA:VOL:CLE")
        self._write("FORM:BORD SWAP")
        command = f"SOUR{ch}:DATA:ARB {self.arb_name},"
        self.transport.write_binary_values(command, (u / peak).astype(np.float32).tolist(), datatype="f",
                                           is_big_endian=False)
        self._drain_errors(command + "<block>")
        self._write(f"SOUR{ch}:FUNC ARB")
        self._write(f"SOUR{ch}:FUNC:ARB {self.arb_name}")
        self._write(f"SOUR{ch}:FUNC:ARB:SRAT {fs_Hz:.10g}")
        self._write(f"OUTP{ch}:LOAD INF")
        self._write(f"SOUR{ch}:VOLT {2 * peak:.6g}")
        self._write(f"SOUR{ch}:VOLT:OFFS 0")
        self._loaded = (u.size, fs_Hz, peak)

    def arm(self) -> None:
        if self._loaded is None:
            raise InstrumentError("arm() before load()", instrument=self._link.instrument)
        ch = self.channel
        for command in ("BURS:MODE TRIG", "BURS:NCYC 1", "BURS:STAT ON", f"TRIG{ch}:SOUR BUS", "OUTP:TRIG ON",
                        f"OUTP{ch} ON"):
            self._write(command)

    def fire(self) -> None:
        if self._loaded is None:
            raise InstrumentError("fire() before load()", instrument=self._link.instrument)
        self._write("*TRG")

    def wait_done(self, timeout_s: float) -> None:
        self._link.send("*OPC?")
        old, self._link.timeout_s = self._link.timeout_s, timeout_s
        try:
            reply = self._link.read_line("*OPC?")
        finally:
            self._link.timeout_s = old
        if reply.strip() not in ("1", "+1"):
            raise GarbledReplyError("*OPC? did not return 1", instrument=self._link.instrument,
                                    command="*OPC?", reply=reply)
        self._drain_errors("*OPC?")

    def reset(self) -> None:
        """``*RST; *CLS`` (``*RST`` alone leaves the error queue)."""
        self._write("*RST;*CLS")
