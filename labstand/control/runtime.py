"""The stand's controller running: one :meth:`LqgRuntime.step` per sample clock.

The law is :class:`labstand.control.discrete.DiscreteLqg`'s, in the order a single-point loop runs it::

    x_f = (I - L C) x_p + L y[k]     the estimate now, from the sample just read
    u_c = -K x_f                      the controller's command
    u   = (u_c if closed else 0) + excitation[k]   what is written for the next clock
    x_p = A x_f + B u                 the prediction, with what was really written

so the estimator follows the strip while an excitation plays with the loop open, and the controller
takes over without a jump in its estimate. The estimate x_f is never formed: with M = I - LC,
u_c = -(KM) x_p - (KL) y and x_p <- (AM) x_p + (AL) y + B u, one dot product and one matrix-vector
product per sample (``bench/bench_control_loop.py`` measures it against the sample period).
"""

from __future__ import annotations

import numpy as np

from labstand.control.discrete import DiscreteLqg


class LqgRuntime:
    """The state of one controller between samples (make one per test; :meth:`reset` to reuse)."""

    def __init__(self, lqg: DiscreteLqg) -> None:
        p = lqg.plant
        n = p.n_states
        self.lqg = lqg
        M = np.eye(n) - lqg.L @ p.C
        self._KM = np.ascontiguousarray((lqg.K @ M)[0])
        self._KL = float((lqg.K @ lqg.L)[0, 0])
        self._AM = np.ascontiguousarray(p.A @ M)
        self._AL = np.ascontiguousarray((p.A @ lqg.L)[:, 0])
        self._B = np.ascontiguousarray(p.B[:, 0])
        self.x_pred = np.zeros(n)
        self.last_control_V = 0.0

    def reset(self) -> None:
        """Estimate at zero: nothing is known of the strip."""
        self.x_pred = np.zeros_like(self.x_pred)
        self.last_control_V = 0.0

    def step(self, y_m_s: float, closed: bool = True, excitation_V: float = 0.0) -> float:
        """One sample: the measured velocity in [m/s]; returns the command to write [V at the amplifier input]."""
        x = self.x_pred
        u_c = -float(self._KM @ x) - self._KL * y_m_s
        u = (u_c if closed else 0.0) + excitation_V
        self.x_pred = self._AM @ x + (self._AL * y_m_s + self._B * u)
        self.last_control_V = u_c
        return u
