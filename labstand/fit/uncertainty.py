"""Error bars of a least-squares model update: what the data support, not just what the noise allows.

Three figures per parameter, each answering a different question:

``std`` (conditional)
    ``s * sqrt(diag((J^T J)^-1))``: the scatter the fit would show if the residual were white noise
    of the size it has, the model form were exact and every fixed parameter were right. It is the
    classical least-squares figure and the smallest of the three.

``std_model_form``
    The same Jacobian, with the residual's *structure* put back (Driscoll and Kraay, Rev. Econ.
    Stat. 80 (1998) 549): scores are summed over the points at each line, then their covariance
    is taken over neighbouring lines with Bartlett weights up to a bandwidth chosen from the
    residual's own correlation (Andrews, Econometrica 59 (1991) 817, AR(1) plug-in). A model-form
    error shows up as residual that is correlated along frequency and across points (a resonance
    the model puts slightly wrong leaves the same pattern at every point); this figure counts it.

``interval_95`` (bootstrap)
    Percentiles of replicate fits: the points are resampled with replacement and, when the raw
    bursts are known, the bursts of each point too (its H1 recomputed from the resampled bursts).
    In theory the second stage counts the noise once more (a point's residual carries its noise
    already; Davison and Hinkley 1997, sec. 3.8, for two-stage data), so its replicates' covariance
    is about the model-form one plus the conditional one; in practice, with ~20 points, the first
    stage alone under-covers (a cluster bootstrap with few clusters is too narrow) and the two
    stages come out close to nominal (bench/bench_fit_acceptance.py). Each replicate is one Gauss-Newton step from the fit with the fit's Jacobian (the
    linearised or "one-step" bootstrap, Davison and Hinkley 1997, sec. 6.2), so 200 replicates cost
    about one fit iteration. Resampling breaks the dependence between points, so the part of the
    model-form covariance the resampling cannot see (Driscoll-Kraay minus the cluster-robust
    covariance over points) is added to every replicate as a Gaussian term.

Notation: residual rows come in (point, line) cells, two real rows (log-magnitude, phase) each;
``J`` is weighted like the residual.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

#: Replicates of the bootstrap by default (the 2.5 % and 97.5 % percentiles settle to ~10 % of the
#: interval width).
DEFAULT_REPLICATES = 200


@dataclass(frozen=True)
class CellResidual:
    """Residual and Jacobian of a fit arranged by cell.

    Attributes
    ----------
    r : (n_points, n_lines, 2) weighted residual (log-magnitude, phase)
    J : (n_points, n_lines, 2, n_par) its Jacobian
    """

    r: np.ndarray
    J: np.ndarray

    @property
    def n_par(self) -> int:
        return self.J.shape[-1]

    def normal_matrix(self) -> np.ndarray:
        Jf = self.J.reshape(-1, self.n_par)
        return Jf.T @ Jf

    def scores(self) -> np.ndarray:
        """(n_points, n_lines, n_par) J^T r of each cell."""
        return np.matmul(self.r[:, :, None, :], self.J)[:, :, 0, :]


def covariance_inverse(A: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric information matrix for use as a covariance.

    A pseudo-inverse would give a direction the data do not inform a variance of *zero* (that is how a
    parameter pushed to where it has no effect comes out "1 +- 0.0003"); here such directions keep the
    huge variance of their tiny eigenvalue, floored at 1e-14 of the largest.
    """
    if not A.size:
        return A
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    floor = 1e-14 * max(float(w.max()), 1e-300)
    return (V / np.maximum(w, floor)) @ V.T


def _psd_root(A: np.ndarray) -> np.ndarray:
    """L with L L^T the positive semi-definite part of the symmetric part of A."""
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def bartlett_bandwidth(series: np.ndarray) -> int:
    """Bartlett-kernel lag truncation from an AR(1) fit of each column (Andrews 1991, eq. 6.4)."""
    x = series - series.mean(axis=0)
    n = x.shape[0]
    if n < 8:
        return 0
    num = den = 0.0
    for col in x.T:
        var = float(col @ col)
        if var <= 0:
            continue
        rho = float(np.clip((col[1:] @ col[:-1]) / var, -0.97, 0.97))
        sigma2 = var / n * (1.0 - rho * rho)
        num += 4.0 * rho * rho * sigma2 * sigma2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2)
        den += sigma2 * sigma2 / (1.0 - rho) ** 4
    if den <= 0:
        return 0
    alpha = num / den
    return int(min(np.floor(1.1447 * (alpha * n) ** (1.0 / 3.0)), n // 4))


def long_run_covariance(h: np.ndarray, bandwidth: int) -> np.ndarray:
    """Sum over |k| <= bandwidth of (1 - |k|/(bandwidth+1)) sum_l h_l h_{l+k}^T for h of shape (n, p)."""
    omega = h.T @ h
    for k in range(1, bandwidth + 1):
        g = h[k:].T @ h[:-k]
        omega += (1.0 - k / (bandwidth + 1.0)) * (g + g.T)
    return omega


@dataclass(frozen=True)
class Uncertainty:
    """Covariances of the search vector (see the module docstring).

    Attributes
    ----------
    conditional : s^2 (J^T J)^-1
    model_form : Driscoll-Kraay covariance
    cluster : cluster-robust covariance over points
    bandwidth : lags used for the model-form covariance
    replicates : (n_replicates, n_par) bootstrap replicates of the search vector (None without)
    resampled_bursts : whether the bootstrap resampled bursts too
    """

    conditional: np.ndarray
    model_form: np.ndarray
    cluster: np.ndarray
    bandwidth: int
    replicates: np.ndarray | None
    resampled_bursts: bool

    def std(self, which: str = "conditional") -> np.ndarray:
        return np.sqrt(np.clip(np.diag(getattr(self, which)), 0.0, None))


def covariances(cells: CellResidual, s2: float, prior_normal: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(A^-1, conditional, model-form, cluster covariances, bandwidth) with A = J^T J (+ prior)."""
    A = cells.normal_matrix()
    if prior_normal is not None:
        A = A + prior_normal
    A_inv = covariance_inverse(A)
    g = cells.scores()
    n_points = g.shape[0]
    h = g.sum(axis=0)                                   # (n_lines, n_par): summed over points
    bandwidth = bartlett_bandwidth(h)
    omega_dk = long_run_covariance(h, bandwidth)
    G = g.sum(axis=1)                                   # (n_points, n_par): summed over lines
    omega_cl = G.T @ G * (n_points / max(n_points - 1, 1))
    return (A_inv, s2 * A_inv, A_inv @ omega_dk @ A_inv, A_inv @ omega_cl @ A_inv, bandwidth)


def bootstrap(cells: CellResidual, *, extra_cov: np.ndarray,
              prior: tuple[np.ndarray, np.ndarray] | None = None,
              burst_residuals: Callable[[np.random.Generator, int], Iterable[np.ndarray]] | None = None,
              n_replicates: int = DEFAULT_REPLICATES, seed: int = 0) -> np.ndarray:
    """One-step bootstrap replicates of the search-vector change (see the module docstring).

    Parameters
    ----------
    cells : the weighted residual and Jacobian at the fitted parameters
    extra_cov : (n_par, n_par) covariance of the Gaussian term added to every replicate
    prior : (J_p^T J_p, J_p^T r_p) of prior residuals (a load-cell prior), kept in every replicate
    burst_residuals : ``(rng, n) -> chunks`` giving n residuals of FRFs recomputed from resampled
        bursts, in chunks of shape (m, *cells.r.shape) in replicate order; None keeps the measured FRFs
    n_replicates, seed : replicates and the seed of their random generator

    Returns
    -------
    (n_replicates, n_par) replicate changes of the search vector
    """
    rng = np.random.default_rng(seed)
    n_points, n_par = cells.J.shape[0], cells.n_par
    Jf = cells.J.reshape(n_points, -1, n_par)                      # (point, row, par)
    per_point_A = np.matmul(Jf.transpose(0, 2, 1), Jf)
    prior_A, prior_b = (np.zeros((n_par, n_par)), np.zeros(n_par)) if prior is None else prior
    counts = rng.multinomial(n_points, np.full(n_points, 1.0 / n_points), size=n_replicates).astype(float)
    if burst_residuals is None:
        b = np.matmul(cells.r.reshape(n_points, 1, -1), Jf)[:, 0]            # (point, par)
        rhs = counts @ b + prior_b
    else:
        # (point, replicate, par), chunk by chunk: the residuals of all replicates at once would not fit in cache
        b = np.concatenate([np.matmul(r.reshape(r.shape[0], n_points, -1).transpose(1, 0, 2), Jf)
                            for r in burst_residuals(rng, n_replicates)], axis=1)
        rhs = np.einsum("ki,ikp->kp", counts, b) + prior_b
    A = (counts @ per_point_A.reshape(n_points, -1)).reshape(n_replicates, n_par, n_par) + prior_A
    # a tiny ridge keeps a replicate that drew none of the points informing one parameter solvable
    ridge = 1e-12 * np.trace(per_point_A.sum(axis=0)) / max(n_par, 1)
    steps = -np.linalg.solve(A + ridge * np.eye(n_par), rhs[:, :, None])[:, :, 0]
    root = _psd_root(extra_cov)
    return steps + rng.standard_normal((n_replicates, n_par)) @ root.T


def percentile_interval(replicates: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper percentiles of each column."""
    tail = 50.0 * (1.0 - level)
    return np.percentile(replicates, tail, axis=0), np.percentile(replicates, 100.0 - tail, axis=0)
