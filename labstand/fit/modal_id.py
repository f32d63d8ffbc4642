"""Experimental modal identification: LSCF poles, stabilization chart, LSFD residues, peak picking.

The poles come from the least-squares complex-frequency method (LSCF; for one input it is the
same estimator as polymax/pLSCF) with a common scalar denominator in the discrete ``z``-domain
basis ``z = exp(i omega dt)``, ``dt = 1 / (2 f_max)``: the basis is orthogonal-like on the band, so
the normal equations stay well conditioned up to high model orders. The numerator coefficients
of every output are eliminated analytically (the "reduced normal equations"), so all outputs are
fitted at once for the cost of one small real system per model order.

Poles that persist from one model order to the next (frequency, damping and the modal
participation vector over the outputs) are stable; stable poles are clustered across orders and
the clusters become the identified modes. Residues over all points come from a linear
least-squares frequency-domain (LSFD) fit with those poles fixed, with lower/upper residual terms
for the modes outside the band. Mode shapes for plotting are the residue vectors rotated to be
real, normalised to max ``|.|`` = 1 with the largest entry positive.

Works for any FRF type (displacement, velocity, acceleration per volt or per newton): the
rational model is agnostic, and the residual terms ``(s / omega_c)**k`` cover the static and
inertial remainders of each type.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from labstand.errors import ConfigError

if TYPE_CHECKING:  # scipy.signal (peak finding) is heavy to import; only peak picking needs it
    from labstand.signals.reprocess import FRFPeak

log = logging.getLogger(__name__)

#: Default residual powers k of (s/omega_c)^k in LSFD: 1/s (modes below), 1 and s (modes above).
DEFAULT_RESIDUAL_POWERS: tuple[int, ...] = (-1, 0, 1)


@dataclass(frozen=True)
class StabilityCriteria:
    """Tolerances for calling a pole stable against the previous model order.

    Attributes
    ----------
    frequency_rel : relative change of the natural frequency [-]
    damping_rel : relative change of the damping ratio [-]
    mpf_mac : minimum MAC of the modal participation vector over the outputs [-] (with one input
        the participation lives in the outputs, so this is the consistency of the mode vector)
    max_damping_ratio : poles more damped than this are discarded as computational [-]
    """

    frequency_rel: float = 0.01
    damping_rel: float = 0.05
    mpf_mac: float = 0.98
    max_damping_ratio: float = 0.2


@dataclass(frozen=True)
class StabilizationChart:
    """Poles of every model order, as flat arrays (one entry per pole) for plotting.

    Attributes
    ----------
    order : (n_poles,) model order of each pole
    frequency_Hz : (n_poles,) undamped natural frequency |lambda| / 2 pi [Hz]
    damping_ratio : (n_poles,) -Re(lambda) / |lambda| [-]
    eigenvalue : (n_poles,) complex pole lambda [1/s]
    stable_frequency, stable_damping, stable_mpf : (n_poles,) bool flags against the previous order
    band_Hz : (f_lo, f_hi) band that was fitted [Hz]
    mif_f_Hz, mif : (n_f,) a mode indicator (sum of |H|^2 over outputs, normalised) for the background
    """

    order: np.ndarray
    frequency_Hz: np.ndarray
    damping_ratio: np.ndarray
    eigenvalue: np.ndarray
    stable_frequency: np.ndarray
    stable_damping: np.ndarray
    stable_mpf: np.ndarray
    band_Hz: tuple[float, float]
    mif_f_Hz: np.ndarray
    mif: np.ndarray

    @property
    def stable(self) -> np.ndarray:
        """(n_poles,) bool: stable in frequency, damping and participation."""
        return self.stable_frequency & self.stable_damping & self.stable_mpf

    @property
    def orders(self) -> np.ndarray:
        return np.unique(self.order)


@dataclass(frozen=True)
class ModalIdentification:
    """Identified modes, lowest first.

    Attributes
    ----------
    frequencies_Hz : (n_modes,) natural frequencies |lambda| / 2 pi [Hz]
    damping_ratios : (n_modes,) [-]
    eigenvalues : (n_modes,) complex poles [1/s]
    residues : (n_points, n_modes) complex LSFD residues [FRF unit * 1/s]
    shapes : (n_points, n_modes) real mode shapes, max |.| = 1, largest entry positive
    complexity : (n_modes,) mode-shape complexity 1 - |sum r^2| / sum |r|^2 (0 = real mode) [-]
    x_m : (n_points,) point positions [m] or None
    chart : StabilizationChart or None (None when the poles were given)
    synthesized : (n_points, n_f) the LSFD model at ``f_Hz`` (for overlay plots)
    f_Hz : (n_f,) lines used in the LSFD fit [Hz]
    """

    frequencies_Hz: np.ndarray
    damping_ratios: np.ndarray
    eigenvalues: np.ndarray
    residues: np.ndarray
    shapes: np.ndarray
    complexity: np.ndarray
    x_m: np.ndarray | None
    chart: StabilizationChart | None
    synthesized: np.ndarray
    f_Hz: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.frequencies_Hz.size)


def _as_frf_matrix(f_Hz, H) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(f_Hz, dtype=float)
    Hm = np.atleast_2d(np.asarray(H, dtype=complex))
    if f.ndim != 1 or Hm.shape[1] != f.size:
        raise ConfigError("FRFs must be (n_points, n_f) with one column per frequency line", key="H",
                          value=Hm.shape, allowed=f"(n_points, {f.size})")
    return f, Hm


def _band_mask(f: np.ndarray, H: np.ndarray, band_Hz: tuple[float, float] | None) -> np.ndarray:
    mask = np.all(np.isfinite(H), axis=0) & (f > 0)
    if band_Hz is not None:
        lo, hi = band_Hz
        if not (0 <= lo < hi):
            raise ConfigError("band must be two increasing frequencies", key="band_Hz",
                              value=band_Hz, allowed="0 <= f_lo < f_hi [Hz]")
        mask &= (f >= lo) & (f <= hi)
    if mask.sum() < 8:
        raise ConfigError("too few finite frequency lines in the band to identify modes", key="band_Hz",
                          value=band_Hz, allowed=f"a band holding >= 8 lines of {f.min():g} .. {f.max():g} Hz")
    return mask


def _weights(coherence, H: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-output, per-line weights: 1/|H| scale per output, times sqrt(coherence) if given."""
    n_out = H.shape[0]
    scale = np.sqrt(np.mean(np.abs(H[:, mask]) ** 2, axis=1))
    W = np.ones((n_out, int(mask.sum()))) / np.where(scale > 0, scale, 1.0)[:, None]
    if coherence is not None:
        coh = np.atleast_2d(np.asarray(coherence, dtype=float))
        if coh.shape != H.shape:
            raise ConfigError("coherence must have the shape of H", key="coherence", value=coh.shape,
                              allowed=str(H.shape))
        W = W * np.sqrt(np.clip(coh[:, mask], 0.0, 1.0))
    return W


class _LscfSystem:
    """Per-output blocks of the LSCF normal equations at the maximum order, reused for every order.

    With the basis ``z^k = exp(i k omega dt)`` every block is Toeplitz: ``R[j, k] = Re sum_f w^2
    z^(k-j)`` depends on ``k - j`` only (likewise ``S`` and ``T``), so the blocks come from the
    ``2 n + 1`` lagged sums of each output, ``O(n_out n_f n)`` instead of the ``O(n_out n_f n^2)`` of
    forming ``X^H X`` (Verboven, *Frequency-domain system identification for modal analysis*, 2002,
    sec. 4.3.2): a 20-point FRF of 5 000 lines at order 40 in ~10 ms instead of ~0.5 s.
    """

    def __init__(self, f: np.ndarray, H: np.ndarray, W: np.ndarray, max_order: int, dt: float) -> None:
        omega = 2 * np.pi * f
        self.dt = dt
        n1 = max_order + 1
        E = np.exp(1j * np.outer(omega * dt, np.arange(n1)))    # (n_f, n+1): z^m for the lags m >= 0
        W2 = W * W
        r = (W2 @ E).real                                          # sum w^2 cos(m omega dt)
        t = ((W2 * np.abs(H) ** 2) @ E).real
        s_pos = -((W2 * H) @ E).real                               # S at lag k - j = m >= 0
        s_neg = -((W2 * H.conj()) @ E).real                        # ... and at lag -m
        lag = np.arange(n1)[None, :] - np.arange(n1)[:, None]     # k - j
        self.R = r[:, np.abs(lag)]
        self.T = t[:, np.abs(lag)]
        self.S = np.where(lag >= 0, s_pos[:, np.clip(lag, 0, None)], s_neg[:, np.clip(-lag, 0, None)])

    def solve(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Denominator alpha (order+1,) with alpha[-1] = 1, and numerators beta (n_out, order+1)."""
        k = order + 1
        R, S, T = self.R[:, :k, :k], self.S[:, :k, :k], self.T[:, :k, :k]
        RinvS = np.linalg.solve(R, S)
        M = (T - np.einsum("oji,ojk->oik", S, RinvS)).sum(axis=0)
        alpha = np.empty(k)
        alpha[-1] = 1.0
        alpha[:-1] = np.linalg.solve(M[:-1, :-1], -M[:-1, -1])
        beta = -np.einsum("oij,j->oi", RinvS, alpha)
        return alpha, beta

    def poles(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Physical poles lambda (upper half plane, stable) and their participation vectors."""
        alpha, beta = self.solve(order)
        z = np.roots(alpha[::-1])
        z = z[np.abs(z) > 0]
        lam = np.log(z) / self.dt
        keep = (lam.imag > 0) & (lam.real < 0)
        z, lam = z[keep], lam[keep]
        # residue of N_o/D at z_r: the participation of each output in pole r
        dD = np.polyval(np.polyder(alpha[::-1]), z)
        num = beta @ z[None, :] ** np.arange(beta.shape[1])[:, None]  # (n_out, n_poles): every output at once
        return lam, num / dD[None, :]


def _mac_vec(a: np.ndarray, b: np.ndarray) -> float:
    den = np.vdot(a, a).real * np.vdot(b, b).real
    return float(abs(np.vdot(a, b)) ** 2 / den) if den > 0 else 0.0


def stabilization_chart(f_Hz, H, *, band_Hz: tuple[float, float] | None = None,
                        orders: Sequence[int] | None = None, max_order: int = 40,
                        coherence=None, criteria: StabilityCriteria = StabilityCriteria()) -> StabilizationChart:
    """LSCF poles at every model order with their stability flags.

    Parameters
    ----------
    f_Hz : (n_f,) frequency lines [Hz]
    H : (n_points, n_f) or (n_f,) complex FRFs (any unit)
    band_Hz : (f_lo, f_hi) lines to fit [Hz]; default all finite lines above 0 Hz
    orders : model orders to solve (denominator degree); default 2, 4, ..., ``max_order``
    coherence : optional (n_points, n_f) coherence used as a weight (sqrt)
    criteria : stability tolerances

    Returns
    -------
    StabilizationChart
    """
    f, Hm = _as_frf_matrix(f_Hz, H)
    mask = _band_mask(f, Hm, band_Hz)
    orders = sorted({int(o) for o in (orders if orders is not None else range(2, max_order + 1, 2))})
    if not orders or orders[0] < 1:
        raise ConfigError("model orders must be positive integers", key="orders", value=orders)
    fb = f[mask]
    dt = 1.0 / (2.0 * fb.max())
    system = _LscfSystem(fb, Hm[:, mask], _weights(coherence, Hm, mask), orders[-1], dt)
    rows: list[tuple[int, complex, bool, bool, bool]] = []
    prev_lam = np.zeros(0, complex)
    prev_vec = np.zeros((Hm.shape[0], 0), complex)
    for order in orders:
        try:
            lam, vec = system.poles(order)
        except np.linalg.LinAlgError:
            log.debug("LSCF order %d singular; skipped", order)
            continue
        wn = np.abs(lam)
        zeta = -lam.real / wn
        inband = (zeta < criteria.max_damping_ratio) & (wn / (2 * np.pi) >= fb.min()) & (wn / (2 * np.pi) <= fb.max())
        for lr, vr in zip(lam[inband], vec[:, inband].T):
            sf = sd = sm = False
            if prev_lam.size:
                j = int(np.argmin(np.abs(np.abs(prev_lam) - abs(lr))))
                w0, z0 = abs(prev_lam[j]), -prev_lam[j].real / abs(prev_lam[j])
                sf = abs(abs(lr) - w0) <= criteria.frequency_rel * w0
                z1 = -lr.real / abs(lr)
                sd = sf and abs(z1 - z0) <= criteria.damping_rel * z0
                sm = sf and _mac_vec(vr, prev_vec[:, j]) >= criteria.mpf_mac
            rows.append((order, complex(lr), sf, sd, sm))
        prev_lam, prev_vec = lam[inband], vec[:, inband]
    eig = np.array([r[1] for r in rows], dtype=complex)
    mif = np.sum(np.abs(Hm[:, mask]) ** 2, axis=0)
    return StabilizationChart(
        order=np.array([r[0] for r in rows], dtype=int), frequency_Hz=np.abs(eig) / (2 * np.pi),
        damping_ratio=-eig.real / np.where(np.abs(eig) > 0, np.abs(eig), 1.0), eigenvalue=eig,
        stable_frequency=np.array([r[2] for r in rows], dtype=bool),
        stable_damping=np.array([r[3] for r in rows], dtype=bool),
        stable_mpf=np.array([r[4] for r in rows], dtype=bool),
        band_Hz=(float(fb.min()), float(fb.max())), mif_f_Hz=fb, mif=mif / mif.max())


def select_poles(chart: StabilizationChart, *, near_Hz: Sequence[float] | None = None,
                 window_rel: float = 0.01, min_count: int = 3, require_damping: bool = True) -> np.ndarray:
    """Physical poles from a chart: clusters of fully stable poles across orders.

    ``require_damping=False`` counts poles stable in frequency and participation only: the damping of a
    mode whose half-power bandwidth is narrower than the line spacing wanders from order to order even
    though the mode itself is certain.

    Parameters
    ----------
    chart : StabilizationChart
    near_Hz : if given, one pole per frequency: the stable pole of the highest order within
        ``window_rel`` of it (relative). The window must stay small: a wide one lets a spurious
        low-frequency pole win for the lowest modes.
    window_rel : relative half-width of a cluster, or of the search window around ``near_Hz`` [-]
    min_count : a cluster needs stable poles at this many orders to count as a mode

    Returns
    -------
    (n_modes,) complex poles [1/s], by increasing frequency (NaN where ``near_Hz`` found none)
    """
    stable = chart.stable if require_damping else chart.stable_frequency & chart.stable_mpf
    f, eig, order = chart.frequency_Hz[stable], chart.eigenvalue[stable], chart.order[stable]
    if near_Hz is not None:
        out = []
        for target in near_Hz:
            hit = np.abs(f - target) <= window_rel * target
            if not hit.any():
                out.append(complex(np.nan, np.nan))
                continue
            top = np.max(order[hit])
            cand = np.flatnonzero(hit & (order == top))
            out.append(eig[cand[np.argmin(np.abs(f[cand] - target))]])
        return np.array(out, dtype=complex)
    idx = np.argsort(f)
    clusters: list[list[int]] = []
    for i in idx:
        if clusters and f[i] - f[clusters[-1][0]] <= window_rel * f[clusters[-1][0]]:
            clusters[-1].append(i)
        else:
            clusters.append([i])
    poles = []
    for members in clusters:
        m = np.array(members)
        if np.unique(order[m]).size < min_count:
            continue
        # the highest-order pole is the best fitted; the median guards against one stray
        top = m[order[m] == order[m].max()]
        fm = np.median(f[m])
        poles.append(eig[top[np.argmin(np.abs(f[top] - fm))]])
    poles = np.array(poles, dtype=complex)
    return poles[np.argsort(np.abs(poles))]


def lsfd(f_Hz, H, poles, *, band_Hz: tuple[float, float] | None = None,
         residual_powers: Sequence[int] = DEFAULT_RESIDUAL_POWERS, coherence=None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residues of fixed poles over every output by linear least squares.

    Model: ``H_o(s) = sum_r [R_or/(s - lam_r) + conj(R_or)/(s - conj(lam_r))] + sum_k c_ok (s/w_c)^k``
    with ``w_c`` the band's centre angular frequency.

    Parameters
    ----------
    f_Hz : (n_f,) [Hz];  H : (n_points, n_f) complex FRFs;  poles : (n_modes,) complex [1/s]
    residual_powers : powers k of the residual terms
    coherence : optional weights (sqrt of coherence per line)

    Returns
    -------
    residues : (n_points, n_modes) complex
    residual_coefficients : (n_points, n_terms) complex
    f_used : (n_f_band,) lines fitted [Hz]
    synthesized : (n_points, n_f_band) model at ``f_used``
    """
    f, Hm = _as_frf_matrix(f_Hz, H)
    mask = _band_mask(f, Hm, band_Hz)
    lam = np.asarray(poles, dtype=complex).ravel()
    s = 2j * np.pi * f[mask]
    wc = 2 * np.pi * 0.5 * (f[mask].min() + f[mask].max())
    # real unknowns: Re R, Im R per mode (conjugate pair enforced), then complex residual terms
    pos = 1.0 / (s[:, None] - lam[None, :])
    neg = 1.0 / (s[:, None] - lam.conj()[None, :])
    terms = np.stack([(s / wc) ** k for k in residual_powers], axis=1) if residual_powers else np.zeros((s.size, 0))
    A_c = np.hstack([pos + neg, 1j * (pos - neg), terms, 1j * terms])  # columns multiply real unknowns
    n_m, n_t = lam.size, terms.shape[1]
    W = np.ones_like(Hm[:, mask].real) if coherence is None else np.sqrt(
        np.clip(np.atleast_2d(np.asarray(coherence, dtype=float))[:, mask], 0, 1))
    residues = np.empty((Hm.shape[0], n_m), complex)
    coeffs = np.empty((Hm.shape[0], n_t), complex)
    synth = np.empty((Hm.shape[0], s.size), complex)
    for o in range(Hm.shape[0]):
        Aw = W[o][:, None] * A_c
        A = np.vstack([Aw.real, Aw.imag])
        b = np.concatenate([(W[o] * Hm[o, mask]).real, (W[o] * Hm[o, mask]).imag])
        colscale = np.linalg.norm(A, axis=0)
        colscale[colscale == 0] = 1.0
        sol = np.linalg.lstsq(A / colscale, b, rcond=None)[0] / colscale
        residues[o] = sol[:n_m] + 1j * sol[n_m:2 * n_m]
        coeffs[o] = sol[2 * n_m:2 * n_m + n_t] + 1j * sol[2 * n_m + n_t:]
        synth[o] = A_c @ sol
    return residues, coeffs, f[mask], synth


def modal_frf(f_Hz, poles, residues, *, quantity: str = "receptance") -> np.ndarray:
    """FRFs of given modes: ``sum_r R_r/(s - lam_r) + conj(R_r)/(s - conj(lam_r))``, times ``s`` for mobility
    and ``s**2`` for accelerance (the model LSFD fits; also a clean way to make test data with known modes).

    Parameters
    ----------
    f_Hz : (n_f,) [Hz];  poles : (n_modes,) complex [1/s];  residues : (n_points, n_modes) complex
    quantity : 'receptance', 'mobility' or 'accelerance'

    Returns
    -------
    (n_points, n_f) complex
    """
    powers = {"receptance": 0, "mobility": 1, "accelerance": 2}
    if quantity not in powers:
        raise ConfigError("unknown FRF quantity", key="quantity", value=quantity, allowed=", ".join(powers))
    s = 2j * np.pi * np.asarray(f_Hz, dtype=float)
    lam = np.asarray(poles, dtype=complex).ravel()
    R = np.atleast_2d(np.asarray(residues, dtype=complex))
    if R.shape[1] != lam.size:
        raise ConfigError("one residue column per pole expected", key="residues", value=R.shape,
                          allowed=f"(n_points, {lam.size})")
    pos = 1.0 / (s[:, None] - lam[None, :])
    neg = 1.0 / (s[:, None] - lam.conj()[None, :])
    return (R @ pos.T + R.conj() @ neg.T) * s[None, :] ** powers[quantity]


def real_mode_shapes(residues: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real mode shapes from complex residues, for plotting and MAC.

    Each column is rotated by the angle that makes it as real as possible (principal direction of
    its points in the complex plane), the real part kept, scaled to max ``|.|`` = 1 and signed so
    that the largest entry is positive.

    Returns
    -------
    shapes : (n_points, n_modes) real
    complexity : (n_modes,) 1 - |sum r^2| / sum |r|^2 (0 for a real mode, 1 for a travelling wave)
    """
    R = np.atleast_2d(np.asarray(residues, dtype=complex))
    sq = np.sum(R ** 2, axis=0)
    power = np.sum(np.abs(R) ** 2, axis=0)
    theta = 0.5 * np.angle(sq)
    shapes = (R * np.exp(-1j * theta)[None, :]).real
    peak = np.abs(shapes).max(axis=0)
    shapes = shapes / np.where(peak > 0, peak, 1.0)[None, :]
    imax = np.argmax(np.abs(shapes), axis=0)
    sign = np.sign(shapes[imax, np.arange(shapes.shape[1])])
    shapes = shapes * np.where(sign == 0, 1.0, sign)[None, :]
    complexity = 1.0 - np.abs(sq) / np.where(power > 0, power, 1.0)
    return shapes, complexity


def identify_modes(f_Hz, H, *, x_m=None, band_Hz: tuple[float, float] | None = None,
                   max_order: int = 40, orders: Sequence[int] | None = None, coherence=None,
                   near_Hz: Sequence[float] | None = None, window_rel: float = 0.01, min_count: int = 3,
                   criteria: StabilityCriteria = StabilityCriteria(),
                   residual_powers: Sequence[int] = DEFAULT_RESIDUAL_POWERS) -> ModalIdentification:
    """Identify natural frequencies, damping ratios and mode shapes from FRFs (LSCF + LSFD).

    Parameters
    ----------
    f_Hz : (n_f,) [Hz]
    H : (n_points, n_f) complex FRFs (one input), or (n_f,) for one point
    x_m : (n_points,) point positions [m], carried to the result
    band_Hz : band to fit [Hz]
    max_order, orders : LSCF model orders of the stabilization chart
    coherence : (n_points, n_f) optional weights
    near_Hz : pick one pole near each of these frequencies (e.g. from peak picking) instead of
        taking every stable cluster
    window_rel, min_count : see :func:`select_poles`

    Returns
    -------
    ModalIdentification
    """
    f, Hm = _as_frf_matrix(f_Hz, H)
    chart = stabilization_chart(f, Hm, band_Hz=band_Hz, orders=orders, max_order=max_order,
                                coherence=coherence, criteria=criteria)
    poles = select_poles(chart, near_Hz=near_Hz, window_rel=window_rel, min_count=min_count)
    if near_Hz is not None and np.isnan(poles).any():
        missing = [float(t) for t, p in zip(near_Hz, poles) if np.isnan(p)]
        log.warning("no stable pole within %.1f %% of %s Hz", 100 * window_rel, missing)
        poles = poles[~np.isnan(poles)]
    result = identify_with_poles(f, Hm, poles, x_m=x_m, band_Hz=band_Hz, coherence=coherence,
                                 residual_powers=residual_powers)
    return _with_chart(result, chart)


def _with_chart(result: ModalIdentification, chart: StabilizationChart) -> ModalIdentification:
    from dataclasses import replace

    return replace(result, chart=chart)


def identify_with_poles(f_Hz, H, poles, *, x_m=None, band_Hz: tuple[float, float] | None = None,
                        coherence=None, residual_powers: Sequence[int] = DEFAULT_RESIDUAL_POWERS
                        ) -> ModalIdentification:
    """LSFD residues and real shapes for given poles (no stabilization chart)."""
    f, Hm = _as_frf_matrix(f_Hz, H)
    lam = np.asarray(poles, dtype=complex).ravel()
    lam = lam[np.argsort(np.abs(lam))]
    residues, _, f_used, synth = lsfd(f, Hm, lam, band_Hz=band_Hz, coherence=coherence,
                                      residual_powers=residual_powers)
    shapes, complexity = real_mode_shapes(residues)
    wn = np.abs(lam)
    return ModalIdentification(
        frequencies_Hz=wn / (2 * np.pi), damping_ratios=-lam.real / np.where(wn > 0, wn, 1.0),
        eigenvalues=lam, residues=residues, shapes=shapes, complexity=complexity,
        x_m=None if x_m is None else np.asarray(x_m, dtype=float), chart=None, synthesized=synth,
        f_Hz=f_used)


def peak_pick(f_Hz, H, *, band_Hz: tuple[float, float] | None = None, prominence_dB: float = 6.0,
              min_rel_level_dB: float | None = -30.0) -> tuple[FRFPeak, ...]:
    """Quick look: peaks of the mode indicator sqrt(mean_o |H_o|^2) over all points.

    Returns the peaks as :class:`labstand.signals.FRFPeak` (magnitude in FRF units, RMS over points).
    """
    from labstand.signals.reprocess import find_frf_peaks

    f, Hm = _as_frf_matrix(f_Hz, H)
    finite = np.all(np.isfinite(Hm), axis=0)
    mif = np.full(f.shape, np.nan)
    mif[finite] = np.sqrt(np.mean(np.abs(Hm[:, finite]) ** 2, axis=0))
    lo, hi = band_Hz if band_Hz is not None else (None, None)
    return find_frf_peaks(f, mif, prominence_dB=prominence_dB, min_rel_level_dB=min_rel_level_dB,
                          f_min_Hz=lo, f_max_Hz=hi)


def half_power_damping(f_Hz, H, peak: FRFPeak) -> float:
    """Damping ratio of one peak by the half-power bandwidth of |H| (linear interpolation) [-].

    Returns NaN when the -3 dB points are not both inside the data.
    """
    f = np.asarray(f_Hz, dtype=float)
    Hm = np.abs(np.atleast_2d(np.asarray(H)))
    mag = np.sqrt(np.mean(Hm ** 2, axis=0))  # NaN lines stay NaN and end the search
    level = mag[peak.index] / np.sqrt(2.0)
    i = peak.index
    lo = i
    while lo > 0 and mag[lo] > level:
        lo -= 1
    hi = i
    while hi < mag.size - 1 and mag[hi] > level:
        hi += 1
    if not (mag[lo] <= level and mag[hi] <= level):
        return float("nan")
    f_lo = np.interp(level, [mag[lo], mag[lo + 1]], [f[lo], f[lo + 1]])
    f_hi = np.interp(level, [mag[hi], mag[hi - 1]], [f[hi], f[hi - 1]])
    return float((f_hi - f_lo) / (2.0 * peak.f_Hz))


def plot_stabilization(chart: StabilizationChart, *, identified_Hz: Sequence[float] | None = None, ax=None,
                       title: str = "LSCF stabilization chart"):
    """Stabilization chart figure: poles per order over the normalised mode indicator (log).

    Markers: ``o`` fully stable, ``+`` stable in frequency only, ``.`` new pole. Vertical lines
    mark ``identified_Hz``. Returns the matplotlib Figure (uses ``ax`` if given).
    """
    from matplotlib.figure import Figure

    if ax is None:
        fig = Figure(figsize=(8, 4.5))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    full = chart.stable
    freq_only = chart.stable_frequency & ~full
    new = ~chart.stable_frequency
    ax.plot(chart.frequency_Hz[new], chart.order[new], ".", color="0.6", ms=3, label="new")
    ax.plot(chart.frequency_Hz[freq_only], chart.order[freq_only], "+", color="tab:blue", ms=5,
            label="stable f")
    ax.plot(chart.frequency_Hz[full], chart.order[full], "o", mfc="none", color="tab:red", ms=5,
            label="stable f, zeta, MPF")
    for f in (() if identified_Hz is None else identified_Hz):
        ax.axvline(f, color="k", lw=0.6, ls=":")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("model order")
    ax.set_xlim(*chart.band_Hz)
    twin = ax.twinx()
    twin.semilogy(chart.mif_f_Hz, chart.mif, color="0.3", lw=0.8)
    twin.set_ylabel("mode indicator (normalised) [1]")
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(title)
    return fig
