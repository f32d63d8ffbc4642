"""Analog signal conditioning (the paper's Ithaco 350 Hz low-pass), discretised exactly.

The analog Butterworth or Bessel prototype becomes a discrete filter by the first-order-hold
(triangle) discretisation: for an input that is piecewise linear between samples the discrete output
equals the analog output at the sample instants. Two users need the same filter: the simulated DAQ
(the physics ahead of its ADC) and the orchestrator's monitor read-back check, which must pass gain x
input through the same low-pass as the monitor before comparing them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from labstand.errors import ConfigError

# scipy.signal is imported inside the functions that filter: importing it costs ~1.5 s on a small
# machine, and the report, the fit and the live view load this module without filtering anything.

log = logging.getLogger(__name__)

LOW_PASS_KINDS: tuple[str, ...] = ("butterworth", "bessel")


@dataclass(frozen=True)
class LowPassSpec:
    """An analog low-pass, -3 dB at ``cutoff_Hz`` (Bessel normalised to -3 dB there too)."""

    cutoff_Hz: float = 350.0
    order: int = 4
    kind: str = "butterworth"

    def __post_init__(self) -> None:
        if self.kind not in LOW_PASS_KINDS:
            raise ConfigError("unknown low-pass kind", key="kind", value=self.kind,
                              allowed=", ".join(LOW_PASS_KINDS))
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)) \
                or not 1 <= self.order <= 10:
            raise ConfigError("bad low-pass order", key="order", value=self.order, allowed="an integer 1 .. 10")
        if not (isinstance(self.cutoff_Hz, (int, float)) and np.isfinite(self.cutoff_Hz) and self.cutoff_Hz > 0):
            raise ConfigError("bad low-pass cutoff", key="cutoff_Hz", value=self.cutoff_Hz,
                              allowed="a finite frequency > 0 Hz")


#: Blocks up to this long are filtered by one matrix product (a closed loop streams a few samples at a
#: time, where sosfilt's per-call checks cost more than the filtering).
_SHORT_BLOCK = 16


def _df2t_block_map(sos: np.ndarray, n: int) -> np.ndarray:
    """The linear map [state; x_1..x_n] -> [state after; y_1..y_n] of ``sosfilt`` over n samples.

    The state is sosfilt's ``zi`` of one channel, flattened (section-major, 2 per section); each section
    is the transposed direct form II: y = b0 x + z0, z0 <- b1 x - a1 y + z1, z1 <- b2 x - a2 y. Built by
    running the recursion on the unit vectors (it is linear).
    """
    n_state = 2 * sos.shape[0]
    basis = np.eye(n_state + n)
    z = basis[:n_state].reshape(sos.shape[0], 2, -1).copy()
    xs = basis[n_state:]
    ys = np.empty_like(xs)
    for i in range(n):
        v = xs[i]
        for k, (b0, b1, b2, a0, a1, a2) in enumerate(sos):
            y = b0 * v + z[k, 0]
            z[k, 0] = b1 * v - a1 * y + z[k, 1]
            z[k, 1] = b2 * v - a2 * y
            v = y
        ys[i] = v
    return np.vstack([z.reshape(n_state, -1), ys])


@dataclass(frozen=True)
class DiscreteLowPass:
    """A low-pass as second-order sections at one sample rate (``sos`` for scipy.signal.sosfilt)."""

    sos: np.ndarray
    fs_Hz: float
    spec: LowPassSpec
    _maps: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Filter along the last axis from rest (zero initial state)."""
        from scipy import signal

        return signal.sosfilt(self.sos, x, axis=-1)

    def apply_with_state(self, x: np.ndarray, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Filter along the last axis continuing from ``state`` (None: from rest).

        Returns (output, final state); feeding the final state to the next call filters a signal cut
        into blocks exactly as the whole.
        """
        from scipy import signal

        x = np.asarray(x, dtype=float)
        if state is None:
            state = np.zeros((self.sos.shape[0],) + x.shape[:-1] + (2,))
        n = x.shape[-1]
        if x.ndim > 2 or not 0 < n <= _SHORT_BLOCK:
            return signal.sosfilt(self.sos, x, axis=-1, zi=state)
        M = self._maps.get(n)
        if M is None:
            M = self._maps[n] = _df2t_block_map(self.sos, n)
        n_state = 2 * self.sos.shape[0]
        if x.ndim == 1:                                     # state (sections, 2)
            out = M @ np.concatenate([state.reshape(n_state), x])
            return out[n_state:], out[:n_state].reshape(state.shape)
        # state (sections, channels, 2) -> (2 per section, channels)
        z = state.transpose(0, 2, 1).reshape(n_state, -1)
        out = M @ np.concatenate([z, x.T])
        after = out[:n_state].reshape(state.shape[0], 2, -1).transpose(0, 2, 1)
        return out[n_state:].T, after

    def frequency_response(self, f_Hz: np.ndarray) -> np.ndarray:
        """Discrete response at ``f_Hz`` (complex)."""
        from scipy import signal

        _, h = signal.sosfreqz(self.sos, worN=np.asarray(f_Hz, dtype=float), fs=self.fs_Hz)
        return h


def analog_prototype(spec: LowPassSpec, cutoff_rad_s: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles (rad/s) and gain of the analog low-pass (at ``cutoff_rad_s``, default the spec's)."""
    from scipy import signal

    wc = 2.0 * np.pi * spec.cutoff_Hz if cutoff_rad_s is None else float(cutoff_rad_s)
    if spec.kind == "butterworth":
        return signal.butter(spec.order, wc, analog=True, output="zpk")
    return signal.bessel(spec.order, wc, analog=True, output="zpk", norm="mag")


def analog_state_space(spec: LowPassSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The analog low-pass as x' = A x + B u, y = C x + D u (A in 1/s), a well-scaled realisation.

    The companion form of the filter at its real cutoff has entries from 1 to wc^n (2e13 for the
    4th-order 350 Hz Ithaco), which ruins any Riccati equation it enters. The realisation here is the
    unit-cutoff prototype's, time-scaled (A, B multiplied by wc): entries of order wc, same transfer
    function.
    """
    from scipy import signal

    z, p, k = analog_prototype(spec, cutoff_rad_s=1.0)
    A, B, C, D = signal.zpk2ss(z, p, k)
    wc = 2.0 * np.pi * spec.cutoff_Hz
    return wc * A, wc * B, C, D


@lru_cache(maxsize=32)
def discretise_low_pass(spec: LowPassSpec, fs_Hz: float, derivative: bool = False) -> DiscreteLowPass:
    """First-order-hold discretisation of the analog low-pass at ``fs_Hz``.

    The discrete poles are exp(p dt) exactly; the zeros come from the FOH state-space model and the
    gain is set so that the DC gain is the analog one (1). ``derivative`` discretises s times the
    low-pass instead (the filtered derivative of a piecewise-linear input, exact at the samples; its
    gain is the FOH model's, since its DC gain is 0).
    """
    from scipy import signal

    if not spec.cutoff_Hz < fs_Hz / 2.0:
        raise ConfigError("the low-pass cutoff must be below the Nyquist frequency", key="cutoff_Hz",
                          value=spec.cutoff_Hz, allowed=f"< {fs_Hz / 2:g} Hz at fs = {fs_Hz:g} Hz")
    z, p, k = analog_prototype(spec)
    if derivative:
        A, B, C, D = signal.zpk2ss(np.append(z, 0.0), p, k)
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), 1.0 / fs_Hz, method="foh")
        zd, _pd, kd = signal.ss2zpk(Ad, Bd, Cd, Dd)
        sos = signal.zpk2sos(zd[np.isfinite(zd)], np.exp(p / fs_Hz), kd)
        return DiscreteLowPass(sos=sos, fs_Hz=float(fs_Hz), spec=spec)
    A, B, C, D = signal.zpk2ss(z, p, k)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), 1.0 / fs_Hz, method="foh")
    zd, _pd, _kd = signal.ss2zpk(Ad, Bd, Cd, Dd)
    pd = np.exp(p / fs_Hz)
    zd = zd[np.isfinite(zd)]
    dc = float(np.real(np.prod(1.0 - zd) / np.prod(1.0 - pd)))  # the empty product is 1
    sos = signal.zpk2sos(zd, pd, 1.0 / dc)
    log.debug("low-pass %s discretised at %g Hz: %d sections", spec, fs_Hz, sos.shape[0])
    return DiscreteLowPass(sos=sos, fs_Hz=float(fs_Hz), spec=spec)
