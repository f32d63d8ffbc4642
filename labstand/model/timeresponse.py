"""Exact discretisation of a diagonalised (complex-modal) linear system.

Each complex mode is a one-pole system q' = lam q + u. Holding the input piecewise linear between
samples (first-order hold) the sampled response is exactly

    q[k] = a q[k-1] + c1 u[k] + c0 u[k-1],   a = exp(lam h),

with c0 = (a-1)/lam - c1 and c1 = ((a-1)/lam - h)/(lam h); with a zero-order hold (a DAC's
staircase) c0 = (a-1)/lam, c1 = 0. Nothing is stepped explicitly, so stiff modes are as exact as
slow ones.

Speed: an output Re(W q) of a complex mode and its conjugate is a real second-order filter
(n0 + n1 z^-1 + n2 z^-2) / (1 - 2 Re(a) z^-1 + |a|^2 z^-2). Its all-pole part is shared by every
output point, so each mode is filtered once and the points differ only in three numerator
weights: one scipy lfilter per mode plus three small matrix products.
"""

from __future__ import annotations

import numpy as np


def hold_coefficients(lam: np.ndarray, dt_s: float, hold: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pole ``a`` and input weights (c0 on u[k-1], c1 on u[k]) for each eigenvalue ``lam`` [1/s]."""
    lam = np.asarray(lam, dtype=complex)
    z = lam * dt_s
    am1 = np.expm1(z)
    g0 = am1 / lam  # integral of exp(lam (h - s)) over one step
    if hold == "zoh":
        return am1 + 1.0, g0, np.zeros_like(g0)
    if hold != "foh":
        raise ValueError(f"hold must be 'zoh' or 'foh', got {hold!r}")
    # (expm1(z) - z)/z^2, by its series where the difference would cancel
    small = np.abs(z) < 1e-4
    safe_z = np.where(small, 1.0, z)
    ratio = np.where(small, 0.5 + z / 6.0 + z ** 2 / 24.0, (am1 - z) / safe_z ** 2)
    c1 = ratio * dt_s
    return am1 + 1.0, g0 - c1, c1


def modal_response(drive: np.ndarray, lam: np.ndarray, real_mode: np.ndarray, gains: np.ndarray,
                   dt_s: float, hold: str) -> np.ndarray:
    """Outputs y_p = Re sum_k w_k gains[p, k] q_k of unit-input modes q_k' = lam_k q_k + u.

    Parameters
    ----------
    drive : (n_samples,) input; zero before the record, at rest at its start
    lam : (n_modes,) eigenvalues [1/s]: complex ones stand for their conjugate too (w_k = 2),
        real ones (over-damped modes, ``real_mode``) for themselves (w_k = 1)
    gains : (n_points, n_modes) complex output weights
    hold : 'foh' or 'zoh'

    Returns
    -------
    (n_points, n_samples) real outputs at the sample instants.
    """
    from scipy.signal import lfilter  # here, not at import: scipy.signal takes longer to load than a fit

    u = np.asarray(drive, dtype=float)
    a, c0, c1 = hold_coefficients(lam, dt_s, hold)
    n0, n1 = gains * c1, gains * c0
    abar = a.conj()
    w = np.where(real_mode, 1.0, 2.0)
    r0 = w * n0.real
    r1 = np.where(real_mode, n1.real, w * (n1 - abar * n0).real)
    r2 = np.where(real_mode, 0.0, w * (-abar * n1).real)
    S = np.empty((lam.size, u.size))
    for k in range(lam.size):
        if real_mode[k]:
            den = np.array([1.0, -a[k].real])
        else:
            den = np.array([1.0, -2.0 * a[k].real, abs(a[k]) ** 2])
        S[k] = lfilter([1.0], den, u)
    # one product on the contiguous filter bank, then the delayed numerator terms by shifting
    n_points = gains.shape[0]
    P = np.vstack([r0, r1, r2]) @ S
    y = P[:n_points]
    y[:, 1:] += P[n_points:2 * n_points, :-1]
    y[:, 2:] += P[2 * n_points:, :-2]
    return y
