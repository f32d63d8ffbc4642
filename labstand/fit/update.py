"""FE model updating against measured FRFs: staged least squares with analytic Jacobians.

Fitting FRFs near sharp resonances directly is multimodal: a model resonance a few bandwidths away
from the measured one leaves a residual that no small step reduces. So the fit runs in stages:

1. identify the measured modes (LSCF + LSFD, :mod:`labstand.fit.modal_id`) in the band and pair
   them with the nominal model's modes by MAC;
2. fit the free parameters that move modes (tension, patch, damping) to the identified natural
   frequencies and damping ratios, with weak priors (three spans wide) that keep a parameter the
   modal data cannot see from wandering to a bound;
3. refine all free parameters on the FRFs themselves: residual ``w * log(H_model / H_measured)``
   split in real (log-magnitude, nepers) and imaginary (phase, radians) parts, with the weight
   ``w = sqrt(2 n_avg gamma^2 / (1 - gamma^2))`` from the coherence - the reciprocal of the
   standard deviation of the log-magnitude and phase of an H1 estimate - so the residuals are in
   noise units and a load-cell prior on tension, ``(T - mean)/sigma``, is weighted consistently.

Both stages use the exact Jacobian of :class:`labstand.fit.frf_model.FrfModel` (eigenvalue and
eigenvector sensitivities by Nelson's method, direct differentiation of the remainder), so one
model evaluation per iteration replaces the ``n_free + 1`` of finite differences
(``jacobian='fd'`` keeps those, for comparison).

A day in the lab adds:

- **each point at its own tension** (``tension_offsets_N``: the point's load-cell reading minus
  the block mean, which :func:`labstand.fit.archive_fit.fit_archive` takes from the archive), plus
  optionally a fitted linear drift in measurement order (``fit_drift``). The fitted ``tension_N``
  is then the block's mean true tension.
- **outliers**: ``exclude_points`` leaves points out; the loss (``'huber'`` by default,
  ``'soft_l1'``, or ``'linear'``) acts on each point's RMS residual by iteratively reweighted least
  squares: a point whose RMS exceeds ``loss_scale`` times the median point's is down-weighted
  (Huber: weight ``c / rms``), and reported.
- **identifiability**: after stage 2, and again at the end, the Fisher information of the FRF fit
  says how well the data alone pin each parameter down. A parameter whose one-sigma range is more
  than half its plausible span (:attr:`labstand.fit.parameters.Parameter.span`: a factor 2 for the
  scales and damping coefficients, 1 N, 2 mm) has an effect below the noise: it is held at its
  prior value and reported as not identifiable, rather than with a tiny std at a bound.
- **honest error bars**: :mod:`labstand.fit.uncertainty` (conditional std, model-form std,
  bootstrap interval over points; over their bursts too on request).
- **the measurement chain's own response** (``chain_response``, on by default): what the FRFs
  are per volt of passes two channels (drive monitor, vibrometer) whose responses never match
  exactly: a smooth log-gain change common to every point, ``a (f / f_top)^2`` (the leading even
  term of any two low-passes' mismatch), and a delay between the channels (a vibrometer decoder's,
  an ADC's skew) are fitted with the parameters. Their flat part is the actuator's (only the product
  bimorph x amplifier x vibrometer scale is seen), so ``actuator_scale`` becomes the chain's gain at
  0 Hz; without the terms a chain error of 0.5 % at the band's top lands in it as a bias of 0.2 %
  that no error bar covers (the simulated rig's velocity channel has exactly that: the first-order
  hold's sinc^2 at 4x the DAQ rate).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from labstand import progress
from labstand.blas import helper_threads
from labstand.errors import ConfigError
from labstand.fit import uncertainty as unc
from labstand.fit.frf_model import FrfModel
from labstand.fit.lsq import least_squares_bounded
from labstand.fit.mac import mac_matrix, pair_modes
from labstand.fit.modal_id import ModalIdentification, identify_modes
from labstand.fit.parameters import PARAMETERS, ParameterVector, parse_free
from labstand.model.design import StripDesign
from labstand.model.strip import DEFAULT_AMPLIFIER_GAIN

log = logging.getLogger(__name__)

DEFAULT_BAND_HZ: tuple[float, float] = (5.0, 325.0)
DEFAULT_FREE: tuple[str, ...] = ("tension_N", "patch_position_m", "kv_scale", "actuator_scale")
#: Elements of the model while fitting FRFs. 64 already has frequencies within ~1e-4, but at the
#: strip's 0.2-1 % damping that is a tenth of a half-power bandwidth, enough to bias the fitted
#: Kelvin-Voigt damping by ~1 % and tension by ~2e-4 against a 256-element truth; 128 removes
#: both (residual sigma 1.0 instead of 1.4).
DEFAULT_ELEMENTS = 128
#: Coherence is clipped here so that a noise-free simulation does not get infinite weight.
MAX_COHERENCE = 0.9999
#: Assumed 1-sigma errors of identified modal data in stage 2 (relative).
FREQUENCY_REL_SIGMA = 1e-4
DAMPING_REL_SIGMA = 0.02
#: An identified mode is paired with a model mode only if their shapes agree at least this well ...
MIN_PAIR_MAC = 0.5
#: ... and their frequencies within this ratio (the nominal model is a few % off a real strip; the next
#: mode is 30 % or more away).
MAX_PAIR_FREQUENCY_RATIO = 1.2
#: Losses on the per-point residual (see the module docstring).
LOSSES: tuple[str, ...] = ("linear", "huber", "soft_l1")
DEFAULT_LOSS = "huber"
#: A point is an outlier when its RMS residual exceeds this multiple of the median point's.
DEFAULT_LOSS_SCALE = 3.0
#: A parameter is identifiable when its one-sigma range is below this fraction of its span.
IDENTIFIABLE_FRACTION = 0.5
#: ... and when its whole plausible effect (chi^2 of one span) is at least this fraction of the misfit
#: the model leaves unexplained: a parameter that can explain only a sliver of the model-form error
#: is pulled by it to any value (the bare strip's Kelvin-Voigt term: about 1 %; the patch's: > 3000 %).
IDENTIFIABLE_EXCESS_FRACTION = 0.05
#: Width of stage 2's weak priors, in spans.
WEAK_PRIOR_SPANS = 3.0
#: The fitted tension drift: name, search step [N per point] and bounds.
DRIFT_NAME = "tension_drift_N_per_point"
DRIFT_STEP_N = 0.01
DRIFT_BOUND_N = 1.0
JACOBIANS = ("analytic", "fd")
#: The measurement chain's own response, common to every point (``chain_response``): a log-gain change
#: growing as (f / f_top)^2 and a delay. Names, units and bounds (log-gain at f_top [Np]; phase at f_top [rad]).
CHAIN_NAMES = ("chain_log_gain_at_top_Np", "chain_delay_s")
CHAIN_BOUND = 0.5


@dataclass(frozen=True)
class TensionPrior:
    """Load-cell reading of the tension as a Gaussian prior [N]."""

    mean_N: float
    std_N: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mean_N) and np.isfinite(self.std_N) and self.std_N > 0):
            raise ConfigError("tension prior needs a finite mean and a positive standard deviation",
                              key="tension_prior", value=(self.mean_N, self.std_N), allowed="std_N > 0")


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class FittedParameter:
    """One fitted parameter.

    Attributes
    ----------
    value, unit, initial, lower, upper : the fit, its unit, its start (the prior) and its bounds
    std : conditional 1-sigma (white residual, exact model form, other parameters fixed)
    std_model_form : 1-sigma with the residual's correlation over lines and points counted
    interval_95 : (lower, upper) 95 % bootstrap interval (points and bursts resampled, plus the
        model-form term); NaN when no bootstrap ran
    identifiable : False when the data cannot pin it down (then ``value`` is the prior, held)
    note : why it is not identifiable, or other remarks
    """

    name: str
    value: float
    std: float
    unit: str
    initial: float
    lower: float
    upper: float
    identifiable: bool = True
    interval_95: tuple[float, float] = (math.nan, math.nan)
    std_model_form: float = math.nan
    note: str = ""

    @property
    def at_bound(self) -> bool:
        span = self.upper - self.lower
        return self.identifiable and min(self.value - self.lower, self.upper - self.value) <= 1e-6 * span

    def as_dict(self) -> dict:
        return {"value": self.value, "std": _finite_or_none(self.std), "unit": self.unit, "initial": self.initial,
                "lower": self.lower, "upper": self.upper, "at_bound": self.at_bound,
                "identifiable": self.identifiable, "std_model_form": _finite_or_none(self.std_model_form),
                "interval_95": [_finite_or_none(v) for v in self.interval_95], "note": self.note}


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
class PointFit:
    """How one measurement point entered the fit (``number`` is 1-based, as users see points)."""

    number: int
    x_m: float
    rms: float
    weight: float
    downweighted: bool
    tension_offset_N: float

    def as_dict(self) -> dict:
        return {"number": self.number, "x_m": self.x_m, "rms": self.rms, "weight": self.weight,
                "downweighted": self.downweighted, "tension_offset_N": self.tension_offset_N}


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of :func:`fit_frfs`.

    Attributes
    ----------
    design : the fitted design
    parameters : fitted free parameters (identifiable or held at their prior)
    covariance : (n_fitted, n_fitted) conditional covariance of the search vector (log for scales)
        of the parameters that were fitted (identifiable ones, then the drift, then the chain's terms)
    modes : identified modes paired with the fitted model
    mac : (n_identified, n_model) MAC between identified and fitted-model shapes
    residual_rms_initial, residual_rms : RMS of the weighted FRF residual at the start of stage 3 and at the end
    point_rms : (n_points,) RMS weighted residual per fitted point at the end
    n_residuals, n_lines : residual count and frequency lines used
    sigma : residual standard deviation per degree of freedom (1 if the weights are exact)
    polarity_flipped : the measured FRFs were sign-inverted relative to the model and were flipped
    identification : the modal identification the fit started from
    elapsed_s : wall time of the whole fit [s]
    stage_nfev : model evaluations per stage
    correlation : (n_fitted, n_fitted) correlation matrix of ``covariance``
    fitted_names : names of the rows of ``covariance`` and ``correlation``
    fisher_condition_number : condition number of the Fisher information with unit diagonal
        (1 = orthogonal effects; 1e4 and more = some combination is barely determined)
    points : one :class:`PointFit` per fitted point
    excluded_points : 1-based numbers of the points left out
    loss, loss_scale : the robust loss and its scale (RMS of an outlier, in median point RMS)
    drift : the fitted tension drift, or None
    bootstrap_replicates : replicates behind ``interval_95`` (0: none)
    bootstrap_resampled_bursts : whether bursts were resampled (else points only)
    model_form_bandwidth : lines of correlation counted in ``std_model_form``
    chain : the measurement chain's fitted response (log-gain at the top line, delay), or ()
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
    correlation: np.ndarray | None = None
    fitted_names: tuple[str, ...] = ()
    fisher_condition_number: float = math.nan
    points: tuple[PointFit, ...] = ()
    excluded_points: tuple[int, ...] = ()
    loss: str = "linear"
    loss_scale: float = DEFAULT_LOSS_SCALE
    drift: FittedParameter | None = None
    bootstrap_replicates: int = 0
    bootstrap_resampled_bursts: bool = False
    model_form_bandwidth: int = 0
    chain: tuple[FittedParameter, ...] = ()

    def parameter(self, name: str) -> FittedParameter:
        for p in self.parameters + self.chain:
            if p.name == name:
                return p
        if self.drift is not None and name == self.drift.name:
            return self.drift
        raise KeyError(name)

    @property
    def not_identifiable(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters if not p.identifiable)

    @property
    def downweighted_points(self) -> tuple[int, ...]:
        return tuple(p.number for p in self.points if p.downweighted)

    def as_dict(self) -> dict:
        params = {p.name: p.as_dict() for p in self.parameters}
        if self.drift is not None:
            params[self.drift.name] = self.drift.as_dict()
        params.update({p.name: p.as_dict() for p in self.chain})
        corr = None if self.correlation is None else {
            a: {b: _finite_or_none(float(self.correlation[i, j])) for j, b in enumerate(self.fitted_names)}
            for i, a in enumerate(self.fitted_names)}
        return {
            "parameters": params,
            "modes": [m.as_dict() for m in self.modes],
            "residual": {"rms_initial": self.residual_rms_initial, "rms": self.residual_rms,
                         "sigma": self.sigma, "n_residuals": self.n_residuals, "n_lines": self.n_lines,
                         "point_rms": self.point_rms.tolist()},
            "identifiability": {"not_identifiable": list(self.not_identifiable), "correlation": corr,
                                "fisher_condition_number": _finite_or_none(self.fisher_condition_number)},
            "points": [p.as_dict() for p in self.points],
            "robust": {"loss": self.loss, "scale": self.loss_scale, "downweighted": list(self.downweighted_points)},
            "excluded_points": list(self.excluded_points),
            "uncertainty": {"bootstrap_replicates": self.bootstrap_replicates,
                            "bootstrap_resampled_bursts": self.bootstrap_resampled_bursts,
                            "model_form_bandwidth_lines": self.model_form_bandwidth},
            "mac": self.mac.tolist(),
            "polarity_flipped": self.polarity_flipped,
            "elapsed_s": self.elapsed_s,
        }


@dataclass(frozen=True)
class BurstSpectra:
    """Per-burst spectra of each point at some of the FRF's lines, for the bootstrap over bursts.

    ``S_fx`` (n_points, n_bursts, n_f) complex cross spectra drive -> response and ``S_ff``
    (n_points, n_bursts, n_f) drive auto spectra, in the same row order as the FRFs; then
    ``H1 = sum_b S_fx / sum_b S_ff`` (with any common scale). A point with fewer bursts has its
    missing ones as zeros and ``n_bursts`` gives its count. ``line_index`` (n_f,) says which lines of
    the FRF's axis the columns are (None: all of them, in order).
    """

    S_fx: np.ndarray
    S_ff: np.ndarray
    n_bursts: np.ndarray
    line_index: np.ndarray | None = None

    def at_lines(self, lines: np.ndarray) -> "BurstSpectra":
        """The same spectra at some lines of the FRF's axis only (what the bootstrap resamples)."""
        lines = np.asarray(lines, dtype=int)
        columns = lines
        if self.line_index is not None:
            columns = np.searchsorted(self.line_index, lines)
            if np.any(columns >= self.line_index.size) or np.any(self.line_index[np.minimum(
                    columns, self.line_index.size - 1)] != lines):
                raise ValueError("the burst spectra do not hold every line asked for")
        return BurstSpectra(S_fx=self.S_fx[:, :, columns], S_ff=self.S_ff[:, :, columns], n_bursts=self.n_bursts,
                            line_index=lines)

    def resample_counts(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n_points, n, n_bursts) how often each burst is drawn in n resamples, with replacement
        within each point."""
        n_points, n_max = self.S_fx.shape[:2]
        counts = np.zeros((n_points, n, n_max))
        for i, nb in enumerate(self.n_bursts):
            counts[i, :, :nb] = rng.multinomial(int(nb), np.full(int(nb), 1.0 / nb), size=n)
        return counts

    def log_ratios(self, counts: np.ndarray, log_model: np.ndarray, weights: np.ndarray,
                   chunk: int = 25, threads: int | None = None) -> Iterator[np.ndarray]:
        """Weighted ``log(H_model / H_resampled)`` of the resamples ``counts`` (see
        :meth:`resample_counts`), in chunks of ``chunk`` resamples: arrays (m, n_points, n_f, 2) of
        (log-magnitude, phase wrapped to +-pi), 0 where a resample has no value.

        ``log_model`` (n_points, n_f) complex, ``weights`` (n_points, n_f). The resampled H is turned
        by the model's phase before its angle is taken, so the angle is the wrapped phase difference
        itself; chunks keep the work in cache, and run on ``threads`` threads (default:
        :func:`labstand.blas.helper_threads`, at most 2).
        """
        threads = min(2, helper_threads()) if threads is None else int(threads)
        n_f = self.S_fx.shape[2]
        complex_den = np.iscomplexobj(self.S_ff)
        # one matmul for every sum of a chunk: numerator (re, im), then the denominator (re[, im])
        parts = np.concatenate([self.S_fx.real, self.S_fx.imag] +
                               ([self.S_ff.real, self.S_ff.imag] if complex_den else [self.S_ff]), axis=-1)
        cos, sin = np.cos(log_model.imag)[:, None], np.sin(log_model.imag)[:, None]
        log_abs_model, w = log_model.real[:, None], weights[:, None]

        def one(start: int) -> np.ndarray:
            c = counts[:, start:start + chunk]
            sums = np.matmul(c, parts)
            a, b = sums[..., :n_f], sums[..., n_f:2 * n_f]
            if complex_den:
                # H = A / B = A conj(B) / |B|^2: a real positive divisor again
                br, bi = sums[..., 2 * n_f:3 * n_f], sums[..., 3 * n_f:]
                a, b, den = a * br + b * bi, b * br - a * bi, br * br + bi * bi
            else:
                den = sums[..., 2 * n_f:]
            real, imag = a * cos + b * sin, b * cos - a * sin          # H_resampled exp(-i arg H_model) x den
            out = np.empty(c.shape[:2] + (n_f, 2))
            with np.errstate(divide="ignore", invalid="ignore"):
                magnitude = 0.5 * np.log(real * real + imag * imag)
                magnitude -= np.log(den)
                np.multiply(w, log_abs_model - magnitude, out=out[..., 0])
                np.multiply(w, -np.arctan2(imag, real), out=out[..., 1])
            np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
            return out.transpose(1, 0, 2, 3)

        starts = range(0, counts.shape[1], chunk)
        if len(starts) < 2 or threads < 2:
            yield from map(one, starts)
            return
        # numpy leaves the GIL in these loops: the chunks run on the idle cores too
        with ThreadPoolExecutor(max_workers=threads) as pool:
            yield from pool.map(one, starts)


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


def _robust_weights(point_rms: np.ndarray, loss: str, scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(weights, z = rms / c, c) of the per-point loss; c = scale x median point RMS."""
    c = scale * float(np.median(point_rms))
    z = point_rms / c if c > 0 else np.zeros_like(point_rms)
    if loss == "huber":
        w = np.where(z <= 1.0, 1.0, 1.0 / np.maximum(z, 1e-300))
    elif loss == "soft_l1":
        w = 1.0 / np.sqrt(1.0 + z * z)
    else:
        w = np.ones_like(z)
    return w, z, c


def _point_selection(n_points: int, exclude_points: Sequence[int], point_numbers: Sequence[int] | None
                     ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """(kept row mask, 1-based numbers of every row, excluded numbers) with the exclusions checked."""
    numbers = np.arange(1, n_points + 1) if point_numbers is None else np.asarray(point_numbers, dtype=int)
    if numbers.shape != (n_points,):
        raise ConfigError("one point number per FRF row is needed", key="point_numbers",
                          value=len(numbers), allowed=f"{n_points} numbers")
    excluded: list[int] = []
    for value in exclude_points:
        if isinstance(value, bool) or not float(value).is_integer():
            raise ConfigError("point numbers to exclude must be whole numbers", key="exclude_points",
                              value=value, allowed="1-based point numbers, e.g. 12,17")
        number = int(value)
        if number not in numbers:
            raise ConfigError("no such point to exclude", key="exclude_points", value=number,
                              allowed=f"point numbers {int(numbers.min())} .. {int(numbers.max())} of this fit")
        if number not in excluded:
            excluded.append(number)
    keep = ~np.isin(numbers, excluded)
    if keep.sum() < 3:
        raise ConfigError("at least 3 points must remain after the exclusions", key="exclude_points",
                          value=sorted(excluded), allowed=f"at most {n_points - 3} of {n_points} points")
    return keep, numbers, tuple(sorted(excluded))


def _slice_identification(ident: ModalIdentification, keep: np.ndarray) -> ModalIdentification:
    if ident.shapes.shape[0] == keep.sum():
        return ident
    return replace(ident, residues=ident.residues[keep], shapes=ident.shapes[keep],
                   x_m=None if ident.x_m is None else ident.x_m[keep], synthesized=ident.synthesized[keep])


def fit_frfs(f_Hz, x_m, H, *, coherence=None, design: StripDesign | None = None,
             free: Sequence[str] | str = DEFAULT_FREE, band_Hz: tuple[float, float] = DEFAULT_BAND_HZ,
             n_elements: int = DEFAULT_ELEMENTS, method: str = "direct", drive: str = "amplifier",
             amplifier_gain: float = DEFAULT_AMPLIFIER_GAIN, response: str = "velocity",
             n_averages: int | None = None, tension_prior: TensionPrior | None = None,
             bounds: Mapping[str, tuple[float, float]] | None = None, n_modes: int = 3,
             max_lines: int = 500, identification: ModalIdentification | None = None,
             max_nfev: int = 60, tension_offsets_N=None, tension_offset_std_N: float | None = None,
             fit_drift: bool = False, point_order=None,
             exclude_points: Sequence[int] = (), point_numbers: Sequence[int] | None = None,
             loss: str = DEFAULT_LOSS, loss_scale: float = DEFAULT_LOSS_SCALE, identifiability: bool = True,
             jacobian: str = "analytic", bootstrap: int = unc.DEFAULT_REPLICATES,
             burst_spectra: BurstSpectra | Callable[[], BurstSpectra | None] | None = None, seed: int = 0,
             chain_response: bool = True) -> UpdateResult:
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
    n_elements : elements of the model while fitting (see DEFAULT_ELEMENTS)
    method : 'direct' (the only model: exact FRFs of the FE model; kept for compatibility)
    drive, amplifier_gain, response : what the FRFs are, as in :meth:`StripModel.frf`
    n_averages : averages behind each FRF (sets the absolute weight with the coherence)
    tension_prior : load-cell reading of the (block) tension, added as a prior residual
    bounds : {name: (lower, upper)} overriding the defaults
    n_modes : modes to identify and pair (the lowest in the band)
    max_lines : at most this many lines enter the FRF residual (all lines near the modes are kept)
    identification : reuse an identification instead of running LSCF again
    max_nfev : most model evaluations per least-squares stage
    tension_offsets_N : (n_points,) each point's tension minus the block's [N] (its load-cell
        readings relative to the block mean), or None: one tension for all points
    tension_offset_std_N : if given, each point's tension offset is fitted, with ``tension_offsets_N``
        as a Gaussian prior of this std (the load cell's reading noise); else the offsets are used as
        given
    fit_drift : also fit a linear tension drift in measurement order [N per point]
    point_order : (n_points,) measurement order of the points for the drift (default: row order)
    exclude_points : 1-based point numbers to leave out (numbers as ``point_numbers`` gives them)
    point_numbers : (n_points,) 1-based number of each row (default 1 .. n_points)
    loss, loss_scale : robust loss on each point's RMS residual ('huber', 'soft_l1' or 'linear')
        and the RMS, in median point RMS, beyond which a point counts as an outlier
    identifiability : hold parameters the data cannot determine at their prior
    jacobian : 'analytic' (sensitivities) or 'fd' (finite differences, for comparison)
    bootstrap : replicates of the bootstrap interval (0: none)
    burst_spectra : per-burst spectra of the kept rows, to resample bursts in the bootstrap; or a
        function giving them (or None), called when the bootstrap starts (they may be computed on
        another thread meanwhile)
    seed : seed of the bootstrap's random generator
    chain_response : also fit the measurement chain's smooth response common to every point: a
        log-gain change ``a (f / f_top)^2`` and a delay (see the module docstring); False: the chain is
        taken as flat (its gain in ``actuator_scale`` alone)

    Returns
    -------
    UpdateResult
    """
    t0 = time.perf_counter()
    if method != "direct":
        raise ConfigError("unknown model method", key="method", value=method,
                          allowed="'direct' (exact FE FRFs with analytic sensitivities)")
    if loss not in LOSSES:
        raise ConfigError("unknown robust loss", key="loss", value=loss, allowed=", ".join(LOSSES))
    if not (math.isfinite(loss_scale) and loss_scale > 0):
        raise ConfigError("robust loss scale must be positive", key="loss_scale", value=loss_scale, allowed="> 0")
    if jacobian not in JACOBIANS:
        raise ConfigError("unknown Jacobian", key="jacobian", value=jacobian, allowed=", ".join(JACOBIANS))
    f = np.asarray(f_Hz, dtype=float)
    x_all = np.asarray(x_m, dtype=float)
    H_all = np.atleast_2d(np.asarray(H, dtype=complex))
    if H_all.shape != (x_all.size, f.size):
        raise ConfigError("H must be (n_points, n_f)", key="H", value=H_all.shape,
                          allowed=f"({x_all.size}, {f.size})")
    if isinstance(bootstrap, bool) or not (isinstance(bootstrap, (int, np.integer)) and bootstrap >= 0):
        raise ConfigError("bootstrap replicates must be a whole number", key="bootstrap", value=bootstrap,
                          allowed=">= 0 (0: no bootstrap interval)")
    if drive not in ("amplifier", "pzt"):
        raise ConfigError("unknown drive", key="drive", value=drive, allowed="'amplifier' or 'pzt'")
    for key, given in (("tension_offsets_N", tension_offsets_N), ("point_order", point_order)):
        if given is not None and np.shape(given) != (x_all.size,):
            raise ConfigError("one value per FRF row is needed", key=key, value=np.shape(given),
                              allowed=f"({x_all.size},)")
    keep, numbers_all, excluded = _point_selection(x_all.size, exclude_points, point_numbers)
    x, Hmeas, numbers = x_all[keep], H_all[keep], numbers_all[keep]
    coh = None if coherence is None else np.atleast_2d(np.asarray(coherence, dtype=float))[keep]
    offsets = np.zeros(x.size) if tension_offsets_N is None else np.asarray(tension_offsets_N, float)[keep]
    if not np.all(np.isfinite(offsets)):
        raise ConfigError("tension offsets must be finite", key="tension_offsets_N", value=offsets.tolist())
    if tension_offset_std_N is not None and not (math.isfinite(tension_offset_std_N) and tension_offset_std_N > 0):
        raise ConfigError("the std of the point tension readings must be positive", key="tension_offset_std_N",
                          value=tension_offset_std_N, allowed="> 0 N")
    offsets = offsets - offsets.mean()  # the block tension is the mean over the fitted points
    order = np.arange(x_all.size, dtype=float) if point_order is None else np.asarray(point_order, float)
    order = order[keep] - order[keep].mean()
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
    it = names.index("tension_N") if "tension_N" in names else None

    # -- stage 1: identify and pair ----------------------------------------------------------
    ident = (_slice_identification(identification, keep) if identification is not None
             else identify_modes(f, Hmeas, x_m=x, band_Hz=band_Hz, coherence=coh))
    if ident.n_modes == 0:
        raise ConfigError("no stable mode identified in the band; widen the band or check the FRFs",
                          key="band_Hz", value=band_Hz)
    lines = _fit_lines(f, band, ident, max_lines)
    fl = f[lines]
    model = FrfModel(vec, x, fl, n_elements=n_elements,
                     input_scale=float(amplifier_gain) if drive == "amplifier" else 1.0, response=response)
    theta = vec.to_vector(vec.initial)
    lam0, _ = model.modes(theta)
    mac0 = mac_matrix(ident.shapes, model.mode_shapes())
    pairs = pair_modes(mac0, ident.frequencies_Hz, np.abs(lam0) / (2 * np.pi), freq_weight=1.0)
    weak = [p for p in pairs if mac0[p] < MIN_PAIR_MAC]
    if weak:
        log.warning("identified modes at %s Hz match no model mode (MAC < %.1f); left out",
                    [round(float(ident.frequencies_Hz[i]), 2) for i, _ in weak], MIN_PAIR_MAC)
    f_model0 = np.abs(lam0) / (2 * np.pi)
    far = [p for p in pairs if p not in weak
           and abs(math.log(ident.frequencies_Hz[p[0]] / f_model0[p[1]])) > math.log(MAX_PAIR_FREQUENCY_RATIO)]
    if far:
        # a grip slip splits a mode in two (half the points at each tension); the one-to-one pairing then gives
        # the second half to the next model mode, and the modal stage would drag the patch to the grip
        log.warning("identified modes at %s Hz lie more than %g %% from the model modes they resemble (%s Hz); "
                    "left out", [round(float(ident.frequencies_Hz[i]), 2) for i, _ in far],
                    100 * (MAX_PAIR_FREQUENCY_RATIO - 1), [round(float(f_model0[j]), 2) for _, j in far])
    pairs = sorted((p for p in pairs if p not in weak and p not in far),
                   key=lambda p: ident.frequencies_Hz[p[0]])[:n_modes]
    if not pairs:
        raise ConfigError("no identified mode resembles a model mode (all MAC < "
                          f"{MIN_PAIR_MAC}); check the point positions x_m and the FRFs", key="x_m")
    id_idx = np.array([p[0] for p in pairs])
    mod_idx = np.array([p[1] for p in pairs])
    f_id = ident.frequencies_Hz[id_idx]
    z_id = ident.damping_ratios[id_idx]
    log.info("identified %s Hz, paired with model modes %s", np.round(f_id, 2), (mod_idx + 1).tolist())

    def prior_rows(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Load-cell prior residual and its Jacobian row over the design parameters."""
        if tension_prior is None or it is None:
            return np.zeros(0), np.zeros((0, th.size))
        t = vec.to_values(th)[it]
        row = np.zeros((1, th.size))
        row[0, it] = vec.params[it].scale / tension_prior.std_N
        return np.array([(t - tension_prior.mean_N) / tension_prior.std_N]), row

    nfev: dict[str, int] = {}  # model evaluations per stage

    # -- stage 2: modal data ---------------------------------------------------------------
    progress.advance("fitting modal data")
    modal = [i for i, n in enumerate(names) if PARAMETERS[n].modal]
    theta0 = theta.copy()
    if modal:
        has_damping = any("kv" in names[i] or "air" in names[i] for i in modal)
        spans = np.array([vec.params[i].span_in_search_units() for i in modal])

        def modal_rows(sub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            th = theta.copy()
            th[modal] = sub
            lam, dlam = model.modes(th)
            lam, dlam = lam[mod_idx], dlam[mod_idx][:, modal]
            wn = np.abs(lam)
            dwn = (lam.conj()[:, None] * dlam).real / wn[:, None]
            res = [(wn / (2 * np.pi) - f_id) / (f_id * FREQUENCY_REL_SIGMA)]
            jac = [dwn / (2 * np.pi) / (f_id * FREQUENCY_REL_SIGMA)[:, None]]
            if has_damping:
                zeta = -lam.real / wn
                dzeta = -dlam.real / wn[:, None] + (lam.real / wn ** 2)[:, None] * dwn
                res.append((zeta - z_id) / (z_id * DAMPING_REL_SIGMA))
                jac.append(dzeta / (z_id * DAMPING_REL_SIGMA)[:, None])
            pr, pj = prior_rows(th)
            res += [pr, (sub - theta0[modal]) / (WEAK_PRIOR_SPANS * spans)]
            jac += [pj[:, modal], np.diag(1.0 / (WEAK_PRIOR_SPANS * spans))]
            return np.concatenate(res), np.vstack(jac)

        if jacobian == "fd":
            sol = least_squares_bounded(theta[modal], lo_b[modal], hi_b[modal], fun=lambda v: modal_rows(v)[0],
                                        max_nfev=max_nfev)
        else:
            sol = least_squares_bounded(theta[modal], lo_b[modal], hi_b[modal], fun_and_jac=modal_rows,
                                        max_nfev=max_nfev)
        theta[modal] = sol.x
        nfev["modal"] = sol.nfev
        log.info("modal stage: %s after %d evaluations", dict(zip(names, vec.to_values(theta))), sol.nfev)

    # -- stage 3: FRFs -----------------------------------------------------------------------
    progress.advance("fitting FRFs")
    Hl = Hmeas[:, lines]
    W = _weights(None if coh is None else coh[:, lines], Hl.shape, n_averages)
    W = np.where(np.isfinite(Hl) & (Hl != 0), W, 0.0)
    first = model.evaluate(theta, offsets, jacobian=False)
    ratio = _log_ratio(Hl, first.H)
    flipped = bool(np.average(np.abs(np.angle(np.exp(1j * ratio.imag))), weights=W + 1e-300) > np.pi / 2)
    if flipped:
        log.warning("measured FRFs are sign-inverted relative to the model (vibrometer direction?); "
                    "fitting -H")
        Hl = -Hl
        ratio = _log_ratio(Hl, first.H)
    if "actuator_scale" in names:
        # the model is linear in the actuator gain: its log is a weighted mean log-magnitude offset
        k = names.index("actuator_scale")
        theta[k] = np.clip(theta[k] + np.average(-ratio.real, weights=W ** 2 + 1e-300), lo_b[k], hi_b[k])

    n_design = len(names)
    layout = _TensionLayout(offsets, order, fit_drift, tension_offset_std_N)
    n_layout_end = n_design + layout.n
    n_chain = len(CHAIN_NAMES) if chain_response else 0
    n_total = n_layout_end + n_chain
    full_lo = np.concatenate([lo_b, layout.lower, np.full(n_chain, -CHAIN_BOUND)])
    full_hi = np.concatenate([hi_b, layout.upper, np.full(n_chain, CHAIN_BOUND)])
    # the chain's shapes over the lines: log-gain ~ (f / f_top)^2, phase ~ f / f_top (a delay)
    chain_gain_shape, chain_phase_shape = (fl / fl.max()) ** 2, fl / fl.max()

    def chain_log(th: np.ndarray) -> np.ndarray:
        """(n_lines,) log of the chain's response at a full vector (0 without it)."""
        if not n_chain:
            return np.zeros(fl.size)
        a, b = th[n_layout_end:n_layout_end + 2]
        return a * chain_gain_shape + 1j * b * chain_phase_shape
    point_w = np.ones(x.size)

    memo: dict[bytes, tuple[np.ndarray, np.ndarray | None]] = {}

    def model_at(th: np.ndarray, want_jac: bool):
        """The model's FRFs at a full vector; the last few are remembered (the solver, the robust
        reweighting and the error bars ask for the same points again)."""
        key = th[:n_layout_end].tobytes()  # the chain's terms do not change the model
        hit = memo.get(key)
        if hit is not None and (hit.jacobian is not None or not want_jac):
            return hit
        out = model.evaluate(th[:n_design], layout.offsets(th[n_design:n_layout_end]), jacobian=want_jac,
                             tension_derivative=want_jac and layout.n > 0)
        if len(memo) >= 4:
            memo.pop(next(iter(memo)))
        memo[key] = out
        return out

    def cells_at(th: np.ndarray, want_jac: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Weighted residual (n_x, n_l, 2) and Jacobian (n_x, n_l, 2, n_total) at a full vector."""
        out = model_at(th, want_jac)
        want_jac = want_jac and out.jacobian is not None
        sw = np.sqrt(point_w)[:, None] * W
        e = sw * (_log_ratio(out.H, Hl) + chain_log(th))
        r = np.stack([e.real, e.imag], axis=-1)
        if not want_jac:
            return r, None
        # d log H = dH / H, weighted like the residual (0 where the model or the measurement has no value)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(np.isfinite(out.H) & (out.H != 0), sw / out.H, 0.0)
        J = np.empty(r.shape + (n_total,))
        Jd = out.jacobian * scale[..., None]
        J[:, :, 0, :n_design], J[:, :, 1, :n_design] = Jd.real, Jd.imag
        if layout.n:
            # the tension variables act through each point's own tension: one column per point, real mixing
            g = out.tension_derivative * scale
            mix = layout.offset_jacobian()[:, None, :]
            J[:, :, 0, n_design:n_layout_end] = g.real[..., None] * mix
            J[:, :, 1, n_design:n_layout_end] = g.imag[..., None] * mix
        if n_chain:
            J[:, :, :, n_layout_end:] = 0.0
            J[:, :, 0, n_layout_end] = sw * chain_gain_shape
            J[:, :, 1, n_layout_end + 1] = sw * chain_phase_shape
        return r, J

    def priors(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior residuals (load-cell tension, per-point readings) and their Jacobian rows."""
        pr, pj = prior_rows(th[:n_design])
        lr, lj = layout.prior_rows(th[n_design:n_layout_end])
        rows = np.vstack([np.hstack([pj, np.zeros((pj.shape[0], layout.n + n_chain))]),
                          np.hstack([np.zeros((lj.shape[0], n_design)), lj, np.zeros((lj.shape[0], n_chain))])])
        return np.concatenate([pr, lr]), rows

    def stacked(th_full: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, J = cells_at(th_full)
        pr, pj = priors(th_full)
        return np.concatenate([r.ravel(), pr]), np.vstack([J.reshape(-1, n_total), pj])[:, active]

    def solve(th_full: np.ndarray, active: np.ndarray) -> np.ndarray:
        def unpack(sub: np.ndarray) -> np.ndarray:
            th = th_full.copy()
            th[active] = sub
            return th

        if jacobian == "fd":
            def fun(sub: np.ndarray) -> np.ndarray:
                th = unpack(sub)
                r, _ = cells_at(th, want_jac=False)
                return np.concatenate([r.ravel(), priors(th)[0]])

            sol = least_squares_bounded(th_full[active], full_lo[active], full_hi[active], fun=fun,
                                        max_nfev=max_nfev * (1 + layout.n))
        else:
            sol = least_squares_bounded(th_full[active], full_lo[active], full_hi[active],
                                        fun_and_jac=lambda sub: stacked(unpack(sub), active), max_nfev=max_nfev)
        log.debug("FRF stage: %s after %d evaluations (%d steps)", sol.message, sol.nfev, sol.iterations)
        return unpack(sol.x)

    th_full = np.concatenate([theta, layout.start(), np.zeros(n_chain)])
    active = np.ones(n_total, bool)
    notes: dict[str, str] = {}
    frf_evaluations_before = model.n_evaluations
    r0, _ = cells_at(th_full, want_jac=False)
    rms_initial = float(np.sqrt(np.mean(r0 ** 2)))
    s_scale = 1.0  # residual scale the identifiability test uses: the noise before the fit, then the fit's

    def hold_unidentifiable(fitted: bool) -> bool:
        """Hold the parameters the data cannot pin down. Before the fit the test is on the noise alone;
        after it on the model-form covariance too: a parameter whose effect hides in the residual's
        structure (it would only chase the model-form error, to any value) is as unknown as one below
        the noise."""
        r_active, J_active = stacked(th_full, active)
        cov = None
        excess = 0.0
        if fitted:
            r_c, J_c = cells_at(th_full)
            pr_, pj_ = priors(th_full)
            pj_ = pj_[:, active]
            m = r_c.size + pr_.size
            s2_ = float((r_c.ravel() @ r_c.ravel() + pr_ @ pr_) / max(m - int(active.sum()), 1))
            _, cov_c, cov_mf_, _, _ = unc.covariances(unc.CellResidual(r=r_c, J=J_c[..., active]), s2_,
                                                      pj_.T @ pj_)
            cov = np.maximum(np.diag(cov_c), np.diag(cov_mf_))
            excess = max(float(r_active @ r_active) - (r_active.size - int(active.sum())), 0.0)
        held = _not_identifiable(J_active, s_scale, vec, n_design, active, variances=cov, excess_chi2=excess)
        for k, why in held.items():
            active[k], th_full[k] = False, theta0[k]
            notes[names[k]] = why
            log.info("%s %s", names[k], why)
        return bool(held)

    if identifiability:
        hold_unidentifiable(fitted=False)
    for _round in range(8):
        th_full = solve(th_full, active)
        r, _ = cells_at(th_full, want_jac=False)
        rms = np.sqrt(np.mean(r ** 2, axis=(1, 2)) / point_w)  # each point's RMS without its weight
        new_w, _, _ = _robust_weights(rms, loss, loss_scale)
        changed = bool(np.max(np.abs(new_w - point_w)) > 0.01)
        point_w = new_w
        if identifiability:
            s_scale = max(1.0, float(np.sqrt(np.mean(r ** 2))))
            changed = hold_unidentifiable(fitted=True) or changed
        if not changed:
            break
    nfev["frf"] = model.n_evaluations - frf_evaluations_before

    # -- uncertainties -----------------------------------------------------------------------
    r_vec, J_full = stacked(th_full, np.ones(n_total, bool))
    J = J_full[:, active]
    pr, pj = priors(th_full)
    m_res, n_par = r_vec.size, int(active.sum())
    s2 = float(r_vec @ r_vec / max(m_res - n_par, 1))
    r_cells, J_cells = cells_at(th_full)
    cells = unc.CellResidual(r=r_cells, J=J_cells[..., active])
    pj = pj[:, active]
    prior = (pj.T @ pj, pj.T @ pr)
    bandwidth = 0
    cov = cov_mf = cov_cl = np.zeros((n_par, n_par))
    if n_par:
        A_inv, cov, cov_mf, cov_cl, bandwidth = unc.covariances(cells, s2, prior[0])
        held = [k for k in range(n_design) if not active[k]]
        if held:
            # a parameter held at its prior carries its prior uncertainty (one span) into the others
            J_held = J_full[:, held]
            S = -A_inv @ (J.T @ J_held)
            spans = np.array([vec.params[k].span_in_search_units() for k in held])
            cov_held = (S * spans ** 2) @ S.T
            cov_mf = cov_mf + cov_held  # the bootstrap cannot see it: it enters the replicates' extra term
    replicates = None
    if bootstrap and n_par:
        model_H = model_at(th_full, False).H

        if callable(burst_spectra):
            burst_spectra = burst_spectra()
        at_lines = burst_spectra.at_lines(lines) if burst_spectra is not None else None
        # -H1 when the FRFs were flipped; the chain's response on the model's side, as in the residual
        log_model = np.log(model_H) + chain_log(th_full) - (1j * np.pi if flipped else 0.0)
        sw = np.sqrt(point_w)[:, None] * W

        def burst_residuals(rng: np.random.Generator, n: int) -> Iterator[np.ndarray]:
            return at_lines.log_ratios(at_lines.resample_counts(rng, n), log_model, sw)

        replicates = th_full[active] + unc.bootstrap(
            cells, extra_cov=cov_mf - cov_cl, prior=prior, n_replicates=int(bootstrap), seed=seed,
            burst_residuals=burst_residuals if at_lines is not None else None)
    std_c = np.sqrt(np.clip(np.diag(cov), 0, None))
    std_mf = np.sqrt(np.clip(np.diag(cov_mf), 0, None))
    if m_res - pr.size <= n_par:
        std_c[:] = std_mf[:] = np.nan
    # correlation and Fisher information of the named parameters (per-point offsets marginalised)
    index = np.flatnonzero(active)
    named = [j for j, k in enumerate(index) if k < n_design + int(fit_drift) or k >= n_layout_end]
    sub = cov[np.ix_(named, named)]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = sub / np.outer(std_c[named], std_c[named])
        fisher = unc.covariance_inverse(sub)
        d = np.sqrt(np.diag(fisher))
        cond = float(np.linalg.cond(fisher / np.outer(d, d))) if len(named) else math.nan

    # -- results -----------------------------------------------------------------------------
    where = {int(k): j for j, k in enumerate(index)}

    def interval(j: int, k: int | None, step: float = 1.0) -> tuple[float, float]:
        if replicates is None:
            return (math.nan, math.nan)
        lo_r, hi_r = unc.percentile_interval(replicates[:, j])
        if k is None:
            return (float(lo_r * step), float(hi_r * step))
        return (float(vec.to_values_one(k, lo_r)), float(vec.to_values_one(k, hi_r)))

    values = vec.to_values(th_full[:n_design])
    fitted = []
    for k, (n, v, i0, (lo, hi)) in enumerate(zip(names, values, vec.initial, vec.bounds_phys)):
        p = PARAMETERS[n]
        if k not in where:
            fitted.append(FittedParameter(name=n, value=float(i0), std=math.nan, unit=p.unit, initial=float(i0),
                                          lower=lo, upper=hi, identifiable=False, note=notes.get(n, "")))
            continue
        j = where[k]
        fitted.append(FittedParameter(
            name=n, value=float(v), std=float(vec.std_one(k, th_full[k], std_c[j])), unit=p.unit,
            initial=float(i0), lower=lo, upper=hi, interval_95=interval(j, k),
            std_model_form=float(vec.std_one(k, th_full[k], std_mf[j]))))
    drift = None
    if fit_drift:
        j = where[n_design]
        drift = FittedParameter(name=DRIFT_NAME, value=float(th_full[n_design] * DRIFT_STEP_N),
                                std=float(std_c[j] * DRIFT_STEP_N), unit="N", initial=0.0,
                                lower=-DRIFT_BOUND_N, upper=DRIFT_BOUND_N, interval_95=interval(j, None, DRIFT_STEP_N),
                                std_model_form=float(std_mf[j] * DRIFT_STEP_N),
                                note="tension change per point in measurement order")
    chain = []
    if n_chain:
        f_top = float(fl.max())
        # a delay tau in the response: H_measured = H exp(-i omega tau), so the phase at f_top is -2 pi f_top tau
        steps = (1.0, -1.0 / (2 * np.pi * f_top))
        notes_chain = (f"log-gain of the measurement chain at {f_top:.4g} Hz against the model (x (f/{f_top:.4g} Hz)^2 "
                       "below); its flat part is in actuator_scale",
                       "delay of the response channel against the drive reference (negative: it leads)")
        for i, (name, step, why) in enumerate(zip(CHAIN_NAMES, steps, notes_chain)):
            k = n_layout_end + i
            lo_i, hi_i = sorted((-CHAIN_BOUND * step, CHAIN_BOUND * step))
            j = where[k]
            chain.append(FittedParameter(name=name, value=float(th_full[k] * step), std=float(std_c[j] * abs(step)),
                                         unit="Np" if i == 0 else "s", initial=0.0, lower=lo_i, upper=hi_i,
                                         interval_95=tuple(sorted(interval(j, None, step))),
                                         std_model_form=float(std_mf[j] * abs(step)), note=why))

    final_design = vec.design(th_full[:n_design])
    lam, _ = model.modes(th_full[:n_design])
    wn = np.abs(lam)
    mac = mac_matrix(ident.shapes, model.mode_shapes())
    table = tuple(ModeComparison(mode=k + 1, frequency_Hz=float(ident.frequencies_Hz[i]),
                                 damping_ratio=float(ident.damping_ratios[i]),
                                 model_frequency_Hz=float(wn[j] / (2 * np.pi)),
                                 model_damping_ratio=float(-lam[j].real / wn[j]),
                                 mac=float(mac[i, j]), model_mode=int(j) + 1)
                  for k, (i, j) in enumerate(zip(id_idx, mod_idx)))
    point_rms = np.sqrt(np.mean(r_cells ** 2, axis=(1, 2)) / point_w)
    _, z, c = _robust_weights(point_rms, loss, loss_scale)
    point_offsets = layout.offsets(th_full[n_design:n_layout_end])
    points = tuple(PointFit(number=int(nb), x_m=float(xi), rms=float(rm), weight=float(w),
                            downweighted=bool(loss != "linear" and zi > 1.0), tension_offset_N=float(off))
                   for nb, xi, rm, w, zi, off in zip(numbers, x, point_rms, point_w, z, point_offsets))
    if any(p.downweighted for p in points):
        log.warning("points %s down-weighted as outliers (RMS residual > %.3g = %g x the median point's)",
                    [p.number for p in points if p.downweighted], c, loss_scale)
    elapsed = time.perf_counter() - t0
    log.info("fit done in %.2f s: %s", elapsed, {p.name: p.value for p in fitted})
    fitted_names = tuple(names[k] if k < n_design else DRIFT_NAME if k < n_layout_end else
                         CHAIN_NAMES[k - n_layout_end] for k in index[named])
    return UpdateResult(design=final_design, parameters=tuple(fitted), covariance=sub, modes=table, mac=mac,
                        residual_rms_initial=rms_initial, residual_rms=float(np.sqrt(np.mean(r_vec ** 2))),
                        point_rms=point_rms, n_residuals=int(m_res), n_lines=int(lines.size),
                        sigma=float(np.sqrt(s2)), polarity_flipped=flipped, identification=ident,
                        elapsed_s=elapsed, stage_nfev=nfev, correlation=corr, fitted_names=fitted_names,
                        fisher_condition_number=cond, points=points, excluded_points=excluded, loss=loss,
                        loss_scale=float(loss_scale), drift=drift, chain=tuple(chain),
                        bootstrap_replicates=0 if replicates is None else int(bootstrap),
                        bootstrap_resampled_bursts=replicates is not None and burst_spectra is not None,
                        model_form_bandwidth=int(bandwidth))


class _TensionLayout:
    """The tension variables of stage 3 beyond the block tension, after the design parameters.

    ``offsets`` are each point's tension minus the block's from its load cell. With
    ``offset_std_N`` they become free: n - 1 variables span the zero-sum offsets (so the block
    tension stays the mean), each point's reading a Gaussian prior of that std; without, they are
    used as given. ``fit_drift`` adds a linear drift in measurement ``order`` (centred).
    """

    def __init__(self, offsets: np.ndarray, order: np.ndarray, fit_drift: bool, offset_std_N: float | None):
        self.base = offsets
        self.order = order
        self.drift = bool(fit_drift)
        self.std = offset_std_N
        n_points = offsets.size
        if offset_std_N is not None:
            # an orthonormal basis of the zero-sum offsets (Helmert contrasts)
            basis = np.linalg.qr(np.eye(n_points) - 1.0 / n_points)[0][:, :n_points - 1]
            self.basis = basis
        else:
            self.basis = np.zeros((n_points, 0))
        self.n = int(self.drift) + self.basis.shape[1]

    @property
    def lower(self) -> np.ndarray:
        return np.full(self.n, -DRIFT_BOUND_N / DRIFT_STEP_N)

    @property
    def upper(self) -> np.ndarray:
        return np.full(self.n, DRIFT_BOUND_N / DRIFT_STEP_N)

    def start(self) -> np.ndarray:
        z = self.basis.T @ self.base / DRIFT_STEP_N
        return np.concatenate([[0.0] * int(self.drift), z])

    def offsets(self, extra: np.ndarray) -> np.ndarray:
        if self.std is not None:
            out = self.basis @ extra[int(self.drift):] * DRIFT_STEP_N
        else:
            out = self.base.copy()
        if self.drift:
            out = out + extra[0] * DRIFT_STEP_N * self.order
        return out

    def offset_jacobian(self) -> np.ndarray:
        """(n_points, n) d offset_i / d variable."""
        cols = [self.order[:, None] * DRIFT_STEP_N] if self.drift else []
        return np.hstack(cols + [self.basis * DRIFT_STEP_N])

    def prior_rows(self, extra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.std is None:
            return np.zeros(0), np.zeros((0, self.n))
        fitted = self.basis @ extra[int(self.drift):] * DRIFT_STEP_N
        jac = np.hstack([np.zeros((self.base.size, int(self.drift))), self.basis * DRIFT_STEP_N]) / self.std
        return (fitted - self.base) / self.std, jac


def _not_identifiable(J: np.ndarray, s: float, vec: ParameterVector, n_design: int, active: np.ndarray,
                      variances: np.ndarray | None = None, excess_chi2: float = 0.0) -> dict[int, str]:
    """Design parameters (indices into the full vector) the data cannot pin down, with the reason.

    ``J`` holds the active columns (weighted: residuals in noise units), ``s`` the residual scale.
    Moving parameter p by its span with the others re-fitted (the Schur complement, so correlations
    count) changes the fit by ``effect^2 = span^2 / var_p`` (chi^2, noise units). It is identifiable when
    that is at least (2 s)^2, i.e. its one-sigma range at most half its span (``variances``, e.g. the
    model-form ones, are held to the same), and at least :data:`IDENTIFIABLE_EXCESS_FRACTION` of
    ``excess_chi2``, the misfit the model leaves unexplained: a parameter whose whole plausible effect
    is a sliver of the model-form error would be set by that error, to any value.
    """
    idx = np.flatnonzero(active)
    info_cov = unc.covariance_inverse(J.T @ J)
    out: dict[int, str] = {}
    for j, k in enumerate(idx):
        if k >= n_design:
            continue
        p = vec.params[k]
        span = p.span_in_search_units()
        effect2 = span * span / max(info_cov[j, j], 1e-300)
        sigma = s * math.sqrt(max(info_cov[j, j], 0.0))
        if variances is not None:
            sigma = max(sigma, math.sqrt(max(variances[j], 0.0)))
        what = f"a factor {p.span:g}" if p.log else f"{p.span:g} {p.unit}"
        if not sigma <= IDENTIFIABLE_FRACTION * span:
            out[int(k)] = (f"not identifiable: changing it by {what} moves the fit by {span / sigma:.2g} sigma "
                           f"(needs > {1 / IDENTIFIABLE_FRACTION:g}, with the residual's structure counted); "
                           "held at its prior value")
        elif effect2 < IDENTIFIABLE_EXCESS_FRACTION * excess_chi2:
            out[int(k)] = (f"not identifiable: changing it by {what} changes the fit's chi^2 by at most "
                           f"{effect2:.3g}, under {100 * IDENTIFIABLE_EXCESS_FRACTION:g} % of the {excess_chi2:.3g} "
                           "the model leaves unexplained, so its value would follow the model-form error; held "
                           "at its prior value")
    return out
