"""The stand's signal chain around the strip, as one linear plant sampled at the DAQ rate.

What a controller on the stand sees and drives (DESIGN.md section 9)::

    command u[k] [V, amplifier input] ─► DAC (holds it: zero-order hold) ─► amplifier × gain ─► PZT
       ─► strip ─► velocity at the laser spot ─► anti-alias low-pass ─► ADC sample y[k] [m/s]

and one sample of computation: the command computed from y[k] is written during sample k and goes
out at the next clock edge (an NI hardware-timed single-point loop works exactly so), so the strip is
driven on [t_k, t_k+1) by the command computed from y[k-1].

The strip (any state-space model with PZT volts in and velocity out) and the analog filter are joined
in continuous time and sampled *exactly* with the hold, x[k+1] = e^(A h) x[k] + int_0^h e^(A s) ds B u[k]
(the matrix exponential of the augmented [[A, B], [0, 0]] h, Van Loan's construction), so a stiff full
B-spline model is as exact as a modal one. The delay is one more state, d[k+1] = u[k].
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sl

from labstand.errors import ConfigError
from labstand.signals.analog import LowPassSpec, analog_state_space

log = logging.getLogger(__name__)

#: The Trek 50/750's gain [V/V] (DESIGN.md section 2).
DEFAULT_AMPLIFIER_GAIN = 50.0


@dataclass(frozen=True)
class SignalChain:
    """What lies between the controller and the strip.

    Parameters
    ----------
    fs_Hz : float
        The loop's sample clock (DAQ rate) [Hz].
    amplifier_gain : float
        Volts at the PZT per volt of command [V/V].
    low_pass : LowPassSpec or None
        The anti-alias filter on the velocity channel (None: no filter).
    delay_samples : int
        Computation delay in samples: 1 for a single-point loop (read, compute, write for the next
        clock), 0 for an ideal controller that acts at the instant it samples.
    """

    fs_Hz: float
    amplifier_gain: float = DEFAULT_AMPLIFIER_GAIN
    low_pass: LowPassSpec | None = LowPassSpec()
    delay_samples: int = 1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fs_Hz) and self.fs_Hz > 0):
            raise ConfigError("loop sample rate must be positive", key="fs_Hz", value=self.fs_Hz, allowed="> 0 Hz")
        if not (np.isfinite(self.amplifier_gain) and self.amplifier_gain > 0):
            raise ConfigError("amplifier gain must be positive", key="amplifier_gain", value=self.amplifier_gain,
                              allowed="> 0 V/V")
        if self.delay_samples not in (0, 1):
            raise ConfigError("computation delay must be 0 or 1 sample", key="delay_samples",
                              value=self.delay_samples, allowed="0 or 1")
        if self.low_pass is not None and not self.low_pass.cutoff_Hz < self.fs_Hz / 2:
            raise ConfigError("the anti-alias cutoff must be below the loop's Nyquist frequency", key="fs_Hz",
                              value=self.fs_Hz, allowed=f"> {2 * self.low_pass.cutoff_Hz:g} Hz")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.fs_Hz

    @property
    def ideal(self) -> "SignalChain":
        """The same rate and gain without filter or delay: the loop today's design assumes."""
        return replace(self, low_pass=None, delay_samples=0)

    def describe(self) -> str:
        parts = [f"{self.fs_Hz:g} Hz sample clock", f"amplifier x{self.amplifier_gain:g}"]
        parts.append("no anti-alias filter" if self.low_pass is None else
                     f"{self.low_pass.order}th-order {self.low_pass.kind} at {self.low_pass.cutoff_Hz:g} Hz")
        parts.append(f"{self.delay_samples} sample of computation delay")
        return ", ".join(parts)


@dataclass(frozen=True)
class DiscretePlant:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k]: the strip with the chain at the loop rate.

    The state is [strip (n_strip); filter (n_filter); delay (n_delay)]; u is the command at the
    amplifier input [V], y the sampled (filtered) velocity [m/s].
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt_s: float
    n_strip: int
    n_filter: int
    n_delay: int

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def zero_order_hold(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact sampling of x' = A x + B u with u held over each step: (e^(A h), int_0^h e^(A s) ds B)."""
    n, m = A.shape[0], B.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A * dt_s, B * dt_s
    E = sl.expm(aug)
    return E[:n, :n], E[:n, n:]


def continuous_chain(A: np.ndarray, B: np.ndarray, C: np.ndarray, chain: SignalChain
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The strip (PZT volts in, velocity out) in series with the amplifier and the filter, in continuous time.

    Returns (A, B, C, n_filter) of the joined system with input the command [V] and output the filtered
    velocity [m/s].
    """
    n = A.shape[0]
    B_cmd = B * chain.amplifier_gain
    if chain.low_pass is None:
        return A, B_cmd, C, 0
    Af, Bf, Cf, Df = analog_state_space(chain.low_pass)
    if np.any(Df):
        raise ConfigError("the anti-alias filter must be strictly proper (a low-pass has no feedthrough)",
                          key="low_pass", value=chain.low_pass)
    nf = Af.shape[0]
    A_j = np.block([[A, np.zeros((n, nf))], [Bf @ C, Af]])
    B_j = np.vstack([B_cmd, np.zeros((nf, B.shape[1]))])
    C_j = np.hstack([np.zeros((C.shape[0], n)), Cf])
    return A_j, B_j, C_j, nf


def discretise(A: np.ndarray, B: np.ndarray, C: np.ndarray, chain: SignalChain) -> DiscretePlant:
    """The strip model (A, B: PZT volts in; C: velocity at the sensor) with ``chain``, sampled at its rate."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.asarray(C, dtype=float).reshape(-1, A.shape[0])
    A_j, B_j, C_j, nf = continuous_chain(A, B, C, chain)
    Ad, Bd = zero_order_hold(A_j, B_j, chain.dt_s)
    Cd = C_j
    nd = chain.delay_samples
    if nd:
        n = Ad.shape[0]
        Ad = np.block([[Ad, Bd], [np.zeros((1, n)), np.zeros((1, 1))]])
        Bd = np.vstack([np.zeros((n, 1)), np.ones((1, 1))])
        Cd = np.hstack([Cd, np.zeros((Cd.shape[0], 1))])
    return DiscretePlant(A=Ad, B=Bd, C=Cd, dt_s=chain.dt_s, n_strip=A.shape[0], n_filter=nf, n_delay=nd)


def process_noise_covariance(A: np.ndarray, G: np.ndarray, intensity: float, dt_s: float) -> np.ndarray:
    """Covariance int_0^h e^(A s) G W G' e^(A' s) ds of white noise G w (intensity W) over one step.

    Van Loan (1978): with E = expm([[-A, G W G'], [0, A']] h), the covariance is E22' E12.
    """
    n = A.shape[0]
    aug = np.block([[-A, intensity * (G @ G.T)], [np.zeros((n, n)), A.T]]) * dt_s
    E = sl.expm(aug)
    Q = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Q + Q.T)
