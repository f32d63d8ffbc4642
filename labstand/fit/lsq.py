"""Bound-constrained nonlinear least squares for a few parameters: Levenberg-Marquardt with projection.

Why not ``scipy.optimize.least_squares``: the fits here have 1-8 parameters and a Jacobian that
comes with the residual in one model evaluation, so the solver's own work is negligible; importing
scipy.optimize costs ~0.4 s of CPU, a fifth of the 2 s a whole ``labstand fit`` is allowed, and
its callback interface evaluates the model for ``fun`` and again for ``jac`` unless cached.
``bench/bench_fit.py`` runs both on the same fit: same minimum, see its figures.

The method (Madsen, Nielsen and Tingleff, *Methods for non-linear least squares problems*, 2004,
algorithm 3.16, with Marquardt's diagonal scaling): the step solves
``(J^T J + mu diag(J^T J)) dx = -J^T r`` over the parameters not held by a bound (a parameter at
its bound whose gradient points outward is held), is projected onto the box, and is accepted when
the cost falls; ``mu`` follows the gain ratio of actual to predicted decrease.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Residual = Callable[[np.ndarray], np.ndarray]
ResidualAndJacobian = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LsqResult:
    """x, residual ``fun`` and Jacobian ``jac`` at x, ``cost`` = 1/2 |fun|^2, model evaluations
    ``nfev`` (finite differences included), accepted ``iterations``, and why it stopped."""

    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray
    cost: float
    nfev: int
    iterations: int
    message: str


def _fd_jacobian(fun: Residual, x: np.ndarray, r: np.ndarray, upper: np.ndarray, step: float) -> np.ndarray:
    """Forward differences (backward where the step would cross the upper bound)."""
    J = np.empty((r.size, x.size))
    for k in range(x.size):
        h = step * max(1.0, abs(x[k]))
        if x[k] + h > upper[k]:
            h = -h
        xk = x.copy()
        xk[k] += h
        J[:, k] = (fun(xk) - r) / h
    return J


def least_squares_bounded(x0, lower, upper, *, fun_and_jac: ResidualAndJacobian | None = None,
                          fun: Residual | None = None, max_nfev: int = 100, ftol: float = 1e-8,
                          xtol: float = 1e-8, gtol: float = 1e-12, diff_step: float = 1e-6) -> LsqResult:
    """Minimise 1/2 |r(x)|^2 subject to lower <= x <= upper.

    Parameters
    ----------
    x0, lower, upper : start and bounds (x0 is clipped into the box)
    fun_and_jac : ``x -> (r, J)``, the residual and its exact Jacobian; or
    fun : ``x -> r``, with the Jacobian by forward differences of relative step ``diff_step``
    max_nfev : most residual evaluations (finite differences count)
    ftol, xtol, gtol : stop when the cost falls by less than ``ftol`` of itself in an accepted step,
        when every component of the step is below ``xtol`` (1 + |x_k|), or the projected gradient
        is below ``gtol`` of the cost scale
    """
    if (fun_and_jac is None) == (fun is None):
        raise ValueError("give exactly one of fun_and_jac, fun")
    lo = np.asarray(lower, float)
    hi = np.asarray(upper, float)
    x = np.clip(np.asarray(x0, float), lo, hi)
    nfev = 0

    def evaluate(v: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        nonlocal nfev
        nfev += 1
        if fun_and_jac is not None:
            r, J = fun_and_jac(v)
            return np.asarray(r, float), np.asarray(J, float)
        return np.asarray(fun(v), float), None

    def jacobian(v: np.ndarray, r: np.ndarray, J: np.ndarray | None) -> np.ndarray:
        nonlocal nfev
        if J is not None:
            return J
        nfev += v.size
        return _fd_jacobian(fun, v, r, hi, diff_step)

    r, J = evaluate(x)
    J = jacobian(x, r, J)
    cost = 0.5 * float(r @ r)
    A = J.T @ J
    mu = 1e-3  # relative to diag(J^T J): Marquardt's scaling makes it dimensionless
    nu = 2.0
    iterations = 0
    message = "maximum evaluations reached"
    while nfev < max_nfev and x.size:
        g = J.T @ r
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        free = ~held
        if not free.any() or np.max(np.abs(g[free])) <= gtol * max(cost, 1e-300) ** 0.5 * np.sqrt(
                np.max(np.diag(A)) + 1e-300):
            message = "gradient below tolerance"
            break
        Aff = A[np.ix_(free, free)]
        d = np.diag(Aff).copy()
        d = np.maximum(d, 1e-12 * max(float(d.max()), 1e-300))
        try:
            step_f = np.linalg.solve(Aff + mu * np.diag(d), -g[free])
        except np.linalg.LinAlgError:
            mu *= nu
            nu *= 2.0
            continue
        step = np.zeros_like(x)
        step[free] = step_f
        x_new = np.clip(x + step, lo, hi)
        dx = x_new - x
        if np.all(np.abs(dx) <= xtol * (np.abs(x) + 1.0)):
            message = "step below tolerance"
            break
        predicted = -(g @ dx + 0.5 * dx @ A @ dx)
        if predicted <= ftol * cost and mu <= 1.0:
            # the undamped model promises less than the tolerance: converged (trying would only
            # compare round-off)
            message = "predicted reduction below tolerance"
            break
        r_new, J_new = evaluate(x_new)
        cost_new = 0.5 * float(r_new @ r_new)
        actual = cost - cost_new
        rho = actual / predicted if predicted > 0 else -1.0
        if rho > 0 and np.isfinite(cost_new):
            x, r, cost = x_new, r_new, cost_new
            J = jacobian(x, r, J_new)
            A = J.T @ J
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            iterations += 1
            if actual <= ftol * max(cost, 1e-300):
                message = "cost reduction below tolerance"
                break
        else:
            mu *= nu
            nu *= 2.0
    return LsqResult(x=x, fun=r, jac=J, cost=cost, nfev=nfev, iterations=iterations, message=message)
