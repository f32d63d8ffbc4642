"""Free and controlled response of the full-order strip to the paper's initial disturbance.

The plant is always the full B-spline model (state [w; v], 2 n_dof states), so a modal controller is
judged against the modes it does not know. The response of z' = F z is sampled exactly,
z[k+1] = expm(F h) z[k] with no explicit stepping; to keep the Python loop short the samples are
produced in blocks, z[jb + i] = expm(F h)^(jb) z[i], and each block is reduced at once to the
displacement field on a grid, the control voltage and the energy, so a 6 s record at 10 kHz never
holds the whole state history.

Settling is defined two ways (both "stays below from then on", never a first crossing):

- energy: the total energy (strain + kinetic) falls below ``ENERGY_FRACTION`` = 1 % of its initial
  value;
- envelope: max over x of |w(x, t)| falls below ``ENVELOPE_FRACTION`` = 2 % of its initial maximum,
  the 2 % band of classical settling time (4/(zeta omega_n) for a second-order system). Energy
  scales with amplitude squared, so 1 % of the energy is 10 % of the amplitude: the envelope
  criterion is the stricter one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sl

from labstand.control.lqr import LqrDesign, full_order_matrices
from labstand.errors import ConfigError
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

ENERGY_FRACTION = 0.01
ENVELOPE_FRACTION = 0.02
#: Paper, Eq. 30: w(0) = sin(3 pi x / L) / 256 [m], zero velocity.
PAPER_DISTURBANCE_AMPLITUDE_M = 1.0 / 256.0
PAPER_DISTURBANCE_HALF_WAVES = 3
#: Paper, "LQR Control of the Membrane Strip": damped out after 0.15 s with a 40 V peak.
PAPER_SETTLING_TIME_S = 0.15
PAPER_PEAK_VOLTAGE_V = 40.0


@dataclass(frozen=True)
class Simulation:
    """A sampled response of the full-order model.

    Attributes
    ----------
    t_s : (n_t,) sample instants [s]
    x_m : (n_x,) grid positions [m]
    displacement_m : (n_x, n_t) w(x, t) [m]
    voltage_V : (n_t,) PZT voltage u(t) [V] (zeros for the open loop)
    energy_J : (n_t,) total energy 1/2 v'Mv + 1/2 w'Kw [J]
    closed_loop : whether a controller acted
    """

    t_s: np.ndarray
    x_m: np.ndarray
    displacement_m: np.ndarray
    voltage_V: np.ndarray
    energy_J: np.ndarray
    closed_loop: bool

    @property
    def envelope_m(self) -> np.ndarray:
        """(n_t,) max over the grid of |w(x, t)| [m]."""
        return np.abs(self.displacement_m).max(axis=0)

    @property
    def peak_voltage_V(self) -> float:
        return float(np.abs(self.voltage_V).max())

    def settling_time_energy_s(self, fraction: float = ENERGY_FRACTION) -> float | None:
        """Time after which the energy stays below ``fraction`` of E(0) [s]; None if not in the record."""
        return settling_time(self.t_s, self.energy_J, fraction)

    def settling_time_envelope_s(self, fraction: float = ENVELOPE_FRACTION) -> float | None:
        """Time after which max_x |w| stays below ``fraction`` of its value at t = 0 [s]; None if never."""
        return settling_time(self.t_s, self.envelope_m, fraction)


def settling_time(t_s: np.ndarray, level: np.ndarray, fraction: float) -> float | None:
    """First instant after which ``level`` stays below ``fraction * level[0]``.

    Returns None when the last sample is still above the threshold (not settled in the record).
    """
    level = np.asarray(level, dtype=float)
    threshold = fraction * level[0]
    above = np.flatnonzero(level >= threshold)
    if above.size == 0:
        return float(t_s[0])
    last = above[-1]
    if last == level.size - 1:
        return None
    return float(t_s[last + 1])


def paper_displacement_m(x_m: np.ndarray, length_m: float) -> np.ndarray:
    """The paper's initial displacement w(x) = sin(3 pi x/L)/256 [m] at ``x_m`` (Eq. 30)."""
    k = PAPER_DISTURBANCE_HALF_WAVES * np.pi / length_m
    return PAPER_DISTURBANCE_AMPLITUDE_M * np.sin(k * np.asarray(x_m, dtype=float))


def paper_disturbance(model: StripModel) -> np.ndarray:
    """B-spline coefficients of w(0) = sin(3 pi x/L)/256 [m] (L2 projection onto the basis)."""
    L = model.design.length_m
    return model.project_displacement(lambda x: paper_displacement_m(x, L))


def propagate(F: np.ndarray, z0: np.ndarray, dt_s: float, n_samples: int,
              reduce: Callable[[np.ndarray], tuple[np.ndarray, ...]]) -> list[np.ndarray]:
    """Exact samples z(k dt), k = 0 .. n_samples-1, of z' = F z, reduced block by block.

    Parameters
    ----------
    F : (n, n) system matrix [1/s]
    z0 : (n,) or (n, m) initial state(s)
    reduce : maps a block of states (n, n_block) to a tuple of arrays whose last axis is time

    Returns
    -------
    list of the reduced arrays, concatenated along time.
    """
    E = sl.expm(F * dt_s)
    block = max(1, int(np.ceil(np.sqrt(n_samples))))
    first = np.empty((F.shape[0], block))
    z = np.asarray(z0, dtype=float)
    for i in range(block):
        first[:, i] = z
        z = E @ z
    jump = np.linalg.matrix_power(E, block)
    parts: list[tuple[np.ndarray, ...]] = []
    current = first
    done = 0
    while done < n_samples:
        take = min(block, n_samples - done)
        parts.append(reduce(current[:, :take]))
        done += take
        current = jump @ current
    return [np.concatenate([p[i] for p in parts], axis=-1) for i in range(len(parts[0]))]


def simulate_disturbance(model: StripModel, design: LqrDesign | None = None, *,
                         t_end_s: float = 6.0, fs_Hz: float = 10e3, n_grid: int = 51,
                         w0: np.ndarray | None = None) -> Simulation:
    """Response of the full-order model to w(0) (the paper's by default), zero velocity.

    Parameters
    ----------
    model : the plant (its full-order model is used: keep ``n_elements`` modest, 64 is plenty)
    design : the LQR controller (u = -K_full z) or None for the open loop
    t_end_s : record length [s]; the open loop's lightly damped mode 1 needs several seconds
    fs_Hz : sample rate of the record [Hz]
    n_grid : points of the equally spaced x grid, ends included
    w0 : initial displacement coefficients (n_dof,), default :func:`paper_disturbance`

    Returns
    -------
    Simulation
    """
    if not (np.isfinite(t_end_s) and t_end_s > 0):
        raise ConfigError("record length must be positive", key="t_end_s", value=t_end_s, allowed="> 0")
    if not (np.isfinite(fs_Hz) and fs_Hz > 0):
        raise ConfigError("sample rate must be positive", key="fs_Hz", value=fs_Hz, allowed="> 0")
    if int(n_grid) < 2:
        raise ConfigError("grid needs at least 2 points", key="n_grid", value=n_grid, allowed=">= 2")
    A, B = full_order_matrices(model)
    n = model.n_dof
    gain = np.zeros((1, 2 * n)) if design is None else design.gain_full
    F = A - B @ gain
    w0 = paper_disturbance(model) if w0 is None else np.asarray(w0, dtype=float)
    z0 = np.concatenate([w0, np.zeros(n)])
    x = np.linspace(0.0, model.design.length_m, int(n_grid))
    Phi_x = model.basis(x).toarray()
    n_samples = int(np.floor(t_end_s * fs_Hz)) + 1

    def reduce(Z: np.ndarray) -> tuple[np.ndarray, ...]:
        w, v = Z[:n], Z[n:]
        return Phi_x @ w, -(gain @ Z)[0], model.energy_J(w, v)

    field, volts, energy = propagate(F, z0, 1.0 / fs_Hz, n_samples, reduce)
    t = np.arange(n_samples) / fs_Hz
    log.info("simulated %s loop: %d samples, energy %.3g -> %.3g J", "closed" if design else "open",
             n_samples, energy[0], energy[-1])
    return Simulation(t_s=t, x_m=x, displacement_m=field, voltage_V=volts, energy_J=energy,
                      closed_loop=design is not None)
