"""The opened rig: every role built from a validated rig file, made safe on every exit path."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from labstand.errors import ConfigError
from labstand.hal.base import InstrumentBase
from labstand.hal.roles import (ROLE_PROTOCOLS, Acquisition, Amplifier, ChirpSource, LoadCell, ScanStage,
                                VibrometerChannel)
from labstand.hal.safety import BudgetReport
from labstand.rig.loader import ROLES, RigConfig, load_rig
from labstand.rig.registry import BackendContext

log = logging.getLogger(__name__)

#: The drive first: whatever else fails while going safe, the bimorph must be at 0 V.
SAFE_ORDER: tuple[str, ...] = ("chirp_source", "daq", "amplifier", "scan_stage", "vibrometer", "load_cell")


def build_instrument(config: RigConfig, role: str, context: BackendContext) -> Any:
    """Call the role's factory, check that what it returns implements the role, and record it in
    ``context.instruments``."""
    rc = config.roles[role]
    instrument = rc.factory(role, rc.settings, context)
    protocol = ROLE_PROTOCOLS[role]
    if not isinstance(instrument, protocol):
        raise ConfigError(f"backend '{rc.backend}' returned {type(instrument).__name__}, which does not "
                          f"implement {protocol.__name__}", file=str(config.path or "<rig>"),
                          key=f"{role}.backend", value=rc.backend)
    context.instruments[role] = instrument
    return instrument


class BudgetedChirpSource(InstrumentBase):
    """The rig's chirp source: every waveform passes the amplifier's voltage budget before it is loaded.

    So the budget holds for every caller of ``rig.chirp_source.load``, not only for those that remember
    :meth:`Rig.check_drive`. Everything else goes to the wrapped source; driver-specific attributes too.
    """

    def __init__(self, source: ChirpSource, amplifier: Amplifier) -> None:
        self.source = source
        self.amplifier = amplifier

    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        self.amplifier.check_waveform(samples_V, fs_Hz)
        self.source.load(samples_V, fs_Hz)

    def arm(self) -> None:
        self.source.arm()

    def fire(self) -> None:
        self.source.fire()

    def wait_done(self, timeout_s: float) -> None:
        self.source.wait_done(timeout_s)

    def identify(self) -> str:
        return self.source.identify()

    def read_state(self) -> dict[str, Any]:
        return self.source.read_state()

    def safe_state(self) -> None:
        self.source.safe_state()

    def close(self) -> None:
        self.source.close()

    def __getattr__(self, name: str) -> Any:
        if name in ("source", "amplifier"):  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)


class Rig:
    """All instruments of a rig file, opened together.

    Use as a context manager: on leaving the block, however it is left (normal exit, exception,
    KeyboardInterrupt), every instrument goes to its safe state, drive first, then all are closed.

    Examples
    --------
    >>> with Rig.open("sessions/rigs/lab.toml") as rig:      # doctest: +SKIP
    ...     rig.check_drive(u_V, fs_Hz)
    ...     rig.chirp_source.load(u_V, fs_Hz)
    """

    def __init__(self, config: RigConfig, instruments: Mapping[str, Any], context: BackendContext) -> None:
        self.config = config
        self.context = context
        self._instruments = dict(instruments)
        self._closed = False

    @classmethod
    def open(cls, rig: str | Path | RigConfig, *, roles: Iterable[str] | None = None,
             backends: Mapping[str, Callable[..., Any]] | None = None,
             allowed_visa_libraries: Iterable[str] = ()) -> "Rig":
        """Validate (if given a path) and open the rig's instruments.

        Parameters
        ----------
        rig : path or RigConfig
            Rig file or already validated configuration.
        roles : iterable of str, optional
            Open only these roles (default: all present). The amplifier is opened with the chirp source,
        whose voltage budget it holds.
        backends : Mapping[str, factory], optional
            Extra factories by name (see :func:`labstand.rig.load_rig`).
        allowed_visa_libraries : iterable of str
            VISA libraries the command line allowed (see :func:`labstand.rig.load_rig`).

        If opening one instrument fails, the ones already open are made safe and closed before the
        error propagates.
        """
        config = rig if isinstance(rig, RigConfig) else load_rig(rig, backends=backends,
                                                                 allowed_visa_libraries=tuple(allowed_visa_libraries))
        wanted = list(config.roles) if roles is None else list(roles)
        for role in wanted:
            if role not in config.roles:
                raise ConfigError("role not in the rig file", file=str(config.path or "<rig>"), key=role,
                                  allowed=", ".join(config.roles) or "no roles configured")
        if "chirp_source" in wanted and "amplifier" in config.roles and "amplifier" not in wanted:
            wanted.append("amplifier")  # the source's voltage budget lives in the amplifier
        context = BackendContext(rig_path=config.path, rig=config)
        result = cls(config, {}, context)
        try:
            for role in ROLES:
                if role in wanted:
                    result._instruments[role] = build_instrument(config, role, context)
        except BaseException:
            result.shutdown(raise_errors=False)
            raise
        source = result._instruments.get("chirp_source")
        if source is not None:
            if "amplifier" in result._instruments:
                result._instruments["chirp_source"] = BudgetedChirpSource(source, result._instruments["amplifier"])
            else:  # only a simulated rig with allow_missing_limits = true gets here (the loader refuses others)
                log.warning("%s has no [amplifier]: drive waveforms are checked only against the source's "
                            "own limits, not the voltage budget", config.path or "<rig>")
        return result

    def __contains__(self, role: object) -> bool:
        return role in self._instruments

    def get(self, role: str) -> Any:
        """The instrument of ``role``; ConfigError if the rig has none."""
        try:
            return self._instruments[role]
        except KeyError:
            raise ConfigError("this rig has no instrument for the role", file=str(self.config.path or "<rig>"),
                              key=role, allowed=", ".join(self._instruments) or "none") from None

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self._instruments)

    @property
    def chirp_source(self) -> ChirpSource:
        return self.get("chirp_source")

    @property
    def amplifier(self) -> Amplifier:
        return self.get("amplifier")

    @property
    def vibrometer(self) -> VibrometerChannel:
        return self.get("vibrometer")

    @property
    def load_cell(self) -> LoadCell:
        return self.get("load_cell")

    @property
    def scan_stage(self) -> ScanStage:
        return self.get("scan_stage")

    @property
    def daq(self) -> Acquisition:
        return self.get("daq")

    def check_drive(self, samples_V: np.ndarray, fs_Hz: float) -> BudgetReport:
        """Check a drive waveform against the amplifier's voltage budget; SafetyLimitError before any output."""
        return self.amplifier.check_waveform(samples_V, fs_Hz)

    def safe_state(self) -> list[BaseException]:
        """Every instrument to its safe state, drive first. Returns the errors met (all are attempted)."""
        errors: list[BaseException] = []
        for role in SAFE_ORDER:
            instrument = self._instruments.get(role)
            if instrument is None:
                continue
            try:
                instrument.safe_state()
            except Exception as exc:  # keep going: the remaining instruments must still be made safe
                log.exception("%s: safe_state failed", role)
                errors.append(exc)
        made_safe = [r for r in SAFE_ORDER if r in self._instruments]
        if errors:
            log.error("safe state: %d of %d instruments failed to go safe (see above); check the drive is at 0 V",
                      len(errors), len(made_safe))
        else:
            log.info("safe state: drive at 0 V and motion stopped (%s)", ", ".join(made_safe))
        return errors

    def shutdown(self, *, raise_errors: bool = True) -> None:
        """Safe state for all, then close all (reverse opening order). Idempotent."""
        if self._closed:
            return
        self._closed = True
        errors = self.safe_state()
        for role in reversed(list(self._instruments)):
            try:
                self._instruments[role].close()
            except Exception as exc:  # closing the others matters more than this one failure
                log.exception("%s: close failed", role)
                errors.append(exc)
        if errors and raise_errors:
            raise errors[0]

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.shutdown(raise_errors=exc_type is None)
