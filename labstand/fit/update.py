"""FE model updating against measured FRFs: staged least squares with Jacobian uncertainties.

Fitting FRFs near sharp resonances directly is multimodal: a model resonance a few bandwidths away
from the measured one leaves a residual that no small step reduces. So the fit runs in stages:

1. identify the measured modes (LSCF + LSFD, :mod:`labstand.fit.modal_id`) in the band and pair
   them with the nominal model's modes by MAC;
2. fit the free parameters that move modes (tension, patch, damping) to the identified natural
   frequencies and damping ratios (cheap: a few eigen-solves per step);
3. refine all free parameters on the FRFs themselves: residual ``w * log(H_model / H_measured)``
   split in real (log-magnitude, nepers) and imaginary (phase, radians) parts, with the weight
   ``w = sqrt(2 n_avg gamma^2 / (1 - gamma^2))`` from the coherence - the reciprocal of the
   standard deviation of the log-magnitude and phase of an H1 estimate - so the residuals are in
   noise units and a load-cell prior on tension, ``(T - mean)/sigma``, is weighted consistently.

Uncertainties are ``s^2 (J^T J)^-1`` with ``s^2`` the residual variance per degree of freedom,
mapped to physical units by the delta method.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from labstand import progress
from labstand.errors import ConfigError
from labstand.fit.mac import mac_matrix, pair_modes
from labstand.fit.modal_id import ModalIdentification, identify_modes
from labstand.fit.parameters import PARAMETERS, ParameterVector, parse_free
from labstand.model.design import StripDesign
from labstand.model.strip import DEFAULT_AMPLIFIER_GAIN, StripModel

log = logging.getLogger(__name__)

DEFAULT_BAND_HZ: tuple[float, float] = (5.0, 325.0)
DEFAULT_FREE: tuple[str, ...] = ("tension_N", "patch_position_m", "kv_scale", "actuator_scale")
#: Elements of the model while fitting FRFs. 64 already has frequencies within ~1e-4, but at the
#: strip's 0.2-1 % damping that is a tenth of a half-power bandwidth, enough to bias the fitted
#: Kelvin-Voigt damping by ~1 % and tension by ~2e-4 against a 256-element truth; 128 removes
#: both (residual sigma 1.0 instead of 1.4) for ~30 % more time.
DEFAULT_ELEMENTS = 128
#: Coherence is clipped here so that a noise-free simulation does not get infinite weight.
MAX_COHERENCE = 0.9999
#: Assumed 1-sigma errors of identified modal data in stage 2 (relative).
FREQUENCY_REL_SIGMA = 1e-4
DAMPING_REL_SIGMA = 0.02
#: An identified mode is paired with a model mode only if their shapes agree at least this well.
MIN_PAIR_MAC = 0.5


@dataclass(frozen=True)
class TensionPrior:
    """Load-cell reading of the tension as a Gaussian prior [N]."""

    mean_N: float
    std_N: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mean_N) and np.isfinite(self.std_N) and self.std_N > 0):
            raise ConfigError("tension prior needs a finite mean and a positive standard deviation",
                              key="tension_prior", value=(self.mean_N, self.std_N), allowed="std_N > 0")


@dataclass(frozen=True)
class FittedParameter:
    name: str
    value: float
    std: float
    unit: str
    initial: float
    lower: float
    upper: float

    @property
    def at_bound(self) -> bool:
        span = self.upper - self.lower
        return min(self.value - self.lower, self.upper - self.value) <= 1e-6 * span


@dataclass(frozen=True)
class ModeComparison:
    """One identified mode and its paired model mode (frequency error = (measured - model)/measured)."""

    mode: int
    frequency_Hz: float
    damping_ratio: float
    model_frequency_Hz: float
    model_damping_ratio: float
    mac: float
    model_mode: int

    @property
    def frequency_error_pct(self) -> float:
        return 100.0 * (self.frequency_Hz - self.model_frequency_Hz) / self.frequency_Hz

    def as_dict(self) -> dict:
        return {"mode": self.mode, "frequency_Hz": self.frequency_Hz, "damping_ratio": self.damping_ratio,
                "model_frequency_Hz": self.model_frequency_Hz, "model_damping_ratio": self.model_damping_ratio,
                "frequency_error_pct": self.frequency_error_pct, "mac": self.mac, "model_mode": self.model_mode}


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of :func:`fit_frfs`.

    Attributes
    ----------
    design : the fitted design
    parameters : fitted free parameters with 1-sigma uncertainties
    covariance : (n_free, n_free) covariance of the search vector (log for scales)
    modes : identified modes paired with the fitted model
    mac : (n_identified, n_model) MAC between identified and fitted-model shapes
    residual_rms : RMS of the weighted FRF residual at the start of stage 3 and at the end
    point_rms : (n_points,) RMS weighted residual per point at the end
    n_residuals, n_lines : residual count and frequency lines used
    sigma : residual standard deviation per degree of freedom (1 if the weights are exact)
    polarity_flipped : the measured FRFs were sign-inverted relative to the model and were flipped
    identification : the modal identification the fit started from
    elapsed_s : wall time of the whole fit [s]
    """

    design: StripDesign
    parameters: tuple[FittedParameter, ...]
    covariance: np.ndarray
    modes: tuple[ModeComparison, ...]
    mac: np.ndarray
    residual_rms_initial: float
    residual_rms: float
    point_rms: np.ndarray
    n_residuals: int
    n_lines: int
    sigma: float
    polarity_flipped: bool
    identification: ModalIdentification
    elapsed_s: float
    stage_nfev: dict = field(default_factory=dict)

    def parameter(self, name: str) -> FittedParameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def as_dict(self) -> dict:
        return {
            "parameters": {p.name: {"value": p.value, "std": p.std, "unit": p.unit, "initial": p.initial,
                                    "lower": p.lower, "upper": p.upper, "at_bound": p.at_bound}
                           for p in self.parameters},
            "modes": [m.as_dict() for m in self.modes],
            "residual": {"rms_initial": self.residual_rms_initial, "rms": self.residual_rms,
                         "sigma": self.sigma, "n_residuals": self.n_residuals, "n_lines": self.n_lines,
                         "point_rms": self.point_rms.tolist()},
            "mac": self.mac.tolist(),
            "polarity_flipped": self.polarity_flipped,
            "elapsed_s": self.elapsed_s,
        }


def _fit_lines(f: np.ndarray, band: np.ndarray, ident: ModalIdentification, max_lines: int) -> np.ndarray:
    """Indices of the lines to fit: every line near an identified mode plus an even spread elsewhere."""
    idx = np.flatnonzero(band)
    near = np.zeros(f.size, bool)
    df = float(np.median(np.diff(f))) if f.size > 1 else 1.0
    for fn, z in zip(ident.frequencies_Hz, ident.damping_ratios):
        half = max(8.0 * z * fn, 6.0 * df)
        near |= np.abs(f - fn) <= half
    near &= band
    rest = np.setdiff1d(idx, np.flatnonzero(near))
    n_rest = max(max_lines - int(near.sum()), 0)
    if rest.size > n_rest:
        rest = rest[np.unique(np.linspace(0, rest.size - 1, n_rest).round().astype(int))] if n_rest else rest[:0]
    return np.union1d(np.flatnonzero(near), rest)


def _weights(coherence: np.ndarray | None, shape: tuple[int, int], n_averages: int | None) -> np.ndarray:
    if coherence is None:
        return np.ones(shape)
    g2 = np.clip(np.asarray(coherence, dtype=float), 0.0, MAX_COHERENCE)
    n = float(n_averages) if n_averages else 1.0
    return np.sqrt(2.0 * n * g2 / (1.0 - g2))


def _log_ratio(Hm: np.ndarray, H: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.log(Hm / H)
    return np.where(np.isfinite(r), r, 0.0)


def fit_frfs(f_Hz, x_m, H, *, coherence=None, design: StripDesign | None = None,
             free: Sequence[str] | str = DEFAULT_FREE, band_Hz: tuple[float, float] = DEFAULT_BAND_HZ,
             n_elements: int = DEFAULT_ELEMENTS, method: str = "direct", drive: str = "amplifier",
             amplifier_gain: float = DEFAULT_AMPLIFIER_GAIN, response: str = "velocity",
             n_averages: int | None = None, tension_prior: TensionPrior | None = None,
             bounds: Mapping[str, tuple[float, float]] | None = None, n_modes: int = 3,
             max_lines: int = 500, identification: ModalIdentification | None = None,
             max_nfev: int = 60) -> UpdateResult:
    """Update the FE model's free parameters until its FRFs match the measured ones.

    Parameters
    ----------
    f_Hz : (n_f,) frequency lines [Hz]
    x_m : (n_points,) measurement positions from the left grip [m]
    H : (n_points, n_f) complex measured FRFs (velocity per amplifier-input volt by default)
    coherence : (n_points, n_f) ordinary coherence (weights), or None for equal weights
    design : nominal design the fit starts from (StripDesign() by default)
    free : parameter names or aliases (see :mod:`labstand.fit.parameters`)
    band_Hz : band of lines to fit [Hz]
    n_elements, method : the model used while fitting (see DEFAULT_ELEMENTS)
    drive, amplifier_gain, response : what the FRFs are, as in :meth:`StripModel.frf`
    n_averages : averages behind each FRF (sets the absolute weight with the coherence)
    tension_prior : load-cell reading of the tension, added as a prior residual
    bounds : {name: (lower, upper)} overriding the defaults
    n_modes : modes to identify and pair (the lowest in the band)
    max_lines : at most this many lines enter the FRF residual (all lines near the modes are kept)
    identification : reuse an identification instead of running LSCF again

    Returns
    -------
    UpdateResult
    """
    t0 = time.perf_counter()
    f = np.asarray(f_Hz, dtype=float)
    x = np.asarray(x_m, dtype=float)
    Hmeas = np.atleast_2d(np.asarray(H, dtype=complex))
    if Hmeas.shape != (x.size, f.size):
        raise ConfigError("H must be (n_points, n_f)", key="H", value=Hmeas.shape, allowed=f"({x.size}, {f.size})")
    coh = None if coherence is None else np.atleast_2d(np.asarray(coherence, dtype=float))
    design = design or StripDesign()
    names = parse_free(free)
    if tension_prior is not None and "tension_N" not in names:
        # a prior on a fixed parameter constrains nothing: say so rather than look as if it were used
        log.warning("tension prior %.4g +- %.2g N ignored: tension_N is not a free parameter (free: %s)",
                    tension_prior.mean_N, tension_prior.std_N, ", ".join(names))
    vec = ParameterVector(design, names, bounds)
    lo_b, hi_b = vec.bounds_vector()
    band = (f >= band_Hz[0]) & (f <= band_Hz[1]) & np.all(np.isfinite(Hmeas), axis=0) & (f > 0)
    if band.sum() < 16:
        raise ConfigError("too few finite lines in the fit band", key="band_Hz", value=band_Hz,
                          allowed=f"a band inside {f.min():g} .. {f.max():g} Hz with >= 16 lines")

    # -- stage 1: identify and pair ----------------------------------------------------------
    ident = identification or identify_modes(f, Hmeas, x_m=x, band_Hz=band_Hz, coherence=coh)
    if ident.n_modes == 0:
        raise ConfigError("no stable mode identified in the band; widen the band or check the FRFs",
                          key="band_Hz", value=band_Hz)
    nominal = StripModel(design, n_elements)
    n_model = min(ident.n_modes + 3, nominal.n_dof - 2)
    mac0 = mac_matrix(ident.shapes, nominal.mode_shapes(x, n_model))
    f_nom = nominal.modes(n_model).frequencies_Hz
    pairs = pair_modes(mac0, ident.frequencies_Hz, f_nom, freq_weight=1.0)
    weak = [p for p in pairs if mac0[p] < MIN_PAIR_MAC]
    if weak:
        log.warning("identified modes at %s Hz match no model mode (MAC < %.1f); left out",
                    [round(float(ident.frequencies_Hz[i]), 2) for i, _ in weak], MIN_PAIR_MAC)
    pairs = sorted((p for p in pairs if mac0[p] >= MIN_PAIR_MAC), key=lambda p: ident.frequencies_Hz[p[0]])[:n_modes]
    if not pairs:
        raise ConfigError("no identified mode resembles a model mode (all MAC < "
                          f"{MIN_PAIR_MAC}); check the point positions x_m and the FRFs", key="x_m")
    id_idx = np.array([p[0] for p in pairs])
    mod_idx = np.array([p[1] for p in pairs])
    f_id = ident.frequencies_Hz[id_idx]
    z_id = ident.damping_ratios[id_idx]
    log.info("identified %s Hz, paired with model modes %s", np.round(f_id, 2), (mod_idx + 1).tolist())

    def prior_residual(theta: np.ndarray) -> np.ndarray:
        if tension_prior is None or "tension_N" not in names:
            return np.zeros(0)
        t = vec.to_values(theta)[names.index("tension_N")]
        return np.array([(t - tension_prior.mean_N) / tension_prior.std_N])

    # -- stage 2: modal data ---------------------------------------------------------------
    progress.advance("fitting modal data")
    modal = [i for i, n in enumerate(names) if PARAMETERS[n].modal]
    theta = vec.to_vector(vec.initial)
    nfev = {}
    if modal:
        has_damping = any("kv" in names[i] or "air" in names[i] for i in modal)

        def modal_residual(sub: np.ndarray) -> np.ndarray:
            th = theta.copy()
            th[modal] = sub
            res = StripModel(vec.design(th), n_elements).modes(int(mod_idx.max()) + 1)
            r = [(res.frequencies_Hz[mod_idx] - f_id) / (f_id * FREQUENCY_REL_SIGMA)]
            if has_damping:
                r.append((res.damping_ratios[mod_idx] - z_id) / (z_id * DAMPING_REL_SIGMA))
            return np.concatenate(r + [prior_residual(th)])

        sol = least_squares(modal_residual, theta[modal], bounds=(lo_b[modal], hi_b[modal]),
                            x_scale=1.0, diff_step=1e-6, max_nfev=max_nfev)
        theta[modal] = sol.x
        nfev["modal"] = int(sol.nfev)
        log.info("modal stage: %s after %d evaluations", dict(zip(names, vec.to_values(theta))), sol.nfev)

    # -- stage 3: FRFs -----------------------------------------------------------------------
    progress.advance("fitting FRFs")
    lines = _fit_lines(f, band, ident, max_lines)
    fl = f[lines]
    Hl = Hmeas[:, lines]
    W = _weights(None if coh is None else coh[:, lines], Hl.shape, n_averages)

    def model_frf(th: np.ndarray) -> np.ndarray:
        model = StripModel(vec.design(th), n_elements)
        return model.frf(x, fl, drive=drive, response=response, amplifier_gain=amplifier_gain, method=method)

    Hmod = model_frf(theta)
    ratio = _log_ratio(Hl, Hmod)
    flipped = bool(np.average(np.abs(np.angle(np.exp(1j * ratio.imag))), weights=W) > np.pi / 2)
    if flipped:
        log.warning("measured FRFs are sign-inverted relative to the model (vibrometer direction?); "
                    "fitting -H")
        Hl = -Hl
        ratio = _log_ratio(Hl, Hmod)
    if "actuator_scale" in names:
        # the model is linear in the actuator gain: its log is a weighted mean log-magnitude offset
        k = names.index("actuator_scale")
        theta[k] = np.clip(theta[k] + np.average(-ratio.real, weights=W ** 2), lo_b[k], hi_b[k])

    def frf_residual(th: np.ndarray) -> np.ndarray:
        r = W * _log_ratio(model_frf(th), Hl)
        return np.concatenate([r.real.ravel(), r.imag.ravel(), prior_residual(th)])

    r0 = frf_residual(theta)
    sol = least_squares(frf_residual, theta, bounds=(lo_b, hi_b), x_scale=1.0, diff_step=1e-6,
                        max_nfev=max_nfev)
    theta = sol.x
    nfev["frf"] = int(sol.nfev)
    m_res, n_par = sol.fun.size, theta.size
    dof = max(m_res - n_par, 1)
    s2 = float(2.0 * sol.cost / dof)
    J = sol.jac
    try:
        cov = s2 * np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((n_par, n_par), np.nan)
    values = vec.to_values(theta)
    stds = vec.std_values(theta, cov)
    fitted = tuple(FittedParameter(name=n, value=float(v), std=float(s), unit=PARAMETERS[n].unit,
                                   initial=float(i), lower=lo, upper=hi)
                   for n, v, s, i, (lo, hi) in zip(names, values, stds, vec.initial, vec.bounds_phys))

    # -- comparison tables -------------------------------------------------------------------
    final_design = vec.design(theta)
    final = StripModel(final_design, n_elements)
    res_modes = final.modes(n_model)
    shapes = final.mode_shapes(x, n_model)
    mac = mac_matrix(ident.shapes, shapes)
    table = tuple(ModeComparison(mode=k + 1, frequency_Hz=float(ident.frequencies_Hz[i]),
                                 damping_ratio=float(ident.damping_ratios[i]),
                                 model_frequency_Hz=float(res_modes.frequencies_Hz[j]),
                                 model_damping_ratio=float(res_modes.damping_ratios[j]),
                                 mac=float(mac[i, j]), model_mode=int(j) + 1)
                  for k, (i, j) in enumerate(zip(id_idx, mod_idx)))
    n_prior = prior_residual(theta).size
    body = sol.fun[:m_res - n_prior].reshape(2, *Hl.shape)
    point_rms = np.sqrt(np.mean(body[0] ** 2 + body[1] ** 2, axis=1) / 2.0)
    elapsed = time.perf_counter() - t0
    log.info("fit done in %.2f s: %s", elapsed, {p.name: p.value for p in fitted})
    return UpdateResult(design=final_design, parameters=fitted, covariance=cov, modes=table, mac=mac,
                        residual_rms_initial=float(np.sqrt(np.mean(r0 ** 2))),
                        residual_rms=float(np.sqrt(np.mean(sol.fun ** 2))), point_rms=point_rms,
                        n_residuals=int(m_res), n_lines=int(lines.size), sigma=float(np.sqrt(s2)),
                        polarity_flipped=flipped, identification=ident, elapsed_s=elapsed,
                        stage_nfev=nfev)
