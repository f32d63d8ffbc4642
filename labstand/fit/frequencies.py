"""Fit the model to a table of natural frequencies alone, at several tensions at once.

Each row of the table is (tension_N, mode, frequency_Hz). The model is evaluated at every tension
in the table with the same design parameters; the residual of each row is the relative frequency
error. The model frequencies are the undamped ones (eigenvalues of K, M), as in the paper: with
modal damping below 1 % they differ from the damped |lambda| by far less than the table's 1 Hz
resolution, and they cost a fraction of the complex eigen-solve. ``calibrate_on`` restricts the
rows used for fitting to some tensions, and the other rows are predicted - the paper calibrated
its model on 10.5 N and compared the other tensions.

Choice of free parameters (:data:`DEFAULT_FREE`): the patch position and mass, and the stiffness of
the bimorph's lead wires (a spring at the patch's centre). The strip itself (Kapton HN, Table 1) is well
characterised and its tension is measured; the paper does not give the patch position at all, its
bimorph data are the least trustworthy inputs, and it says two lead wires leave the bimorph. Table 2's
mode 1 needs a stiffness that does not scale with the tension (its f1^2 = 409 (T + 2.5 N) Hz^2): a
model whose mode-1 stiffness is proportional to T meets it within 3.0 % at best at all four tensions,
and the patch's bending stiffness does not supply it (Table 2 hardly constrains it: freed beside the
wires it comes out at 6x Table 1 with a log-std of 1.6, so it stays at Table 1's value). Measured
results (64 elements, in air): all four tensions fitted, worst error 1.73 % (without the wires, with
the bending stiffness free instead: 3.17 %); calibrated on 10.5 N, the other tensions predicted
within 2.35 % (without the wires 4.36 %; the paper's model 6.5 %). Three parameters match the three 10.5 N frequencies exactly, so a 10.5 N
calibration leaves no residual to estimate their scatter (std is NaN then).

Besides the design parameters of :mod:`labstand.fit.parameters`, two table-only parameters map
the nominal (load-cell) tension of a row to the tension in the model:
``T_model = tension_scale * T_row + tension_offset_N``. They stand for a load-cell calibration
error; an offset or scale alone cannot be identified from one tension together with the patch,
so they are only sensible when several tensions are calibrated on.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labstand.errors import ConfigError, DataFormatError
from labstand.fit.parameters import PARAMETERS, ParameterVector, canonical_name
from labstand.model.design import StripDesign
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

#: The free parameters used when none are given: where the patch sits, how heavy it is, and the spring
#: of its lead wires. Table 1 gives neither the position nor trustworthy bimorph properties nor the
#: wires, while the strip's own properties (Kapton) are well known and the tension is measured.
DEFAULT_FREE: tuple[str, ...] = ("patch_position_m", "patch_mass_scale", "lead_wire_stiffness_N_m")

#: Table-only parameters: (unit, log?, scale, bounds, start)
TABLE_PARAMETERS: dict[str, tuple[str, bool, float, tuple[float, float], float]] = {
    "tension_scale": ("", True, 1.0, (0.5, 2.0), 1.0),
    "tension_offset_N": ("N", False, 0.1, (-5.0, 5.0), 0.0),
}
TABLE_ALIASES = {"tension_offset": "tension_offset_N"}


@dataclass(frozen=True)
class FrequencyEntry:
    """One measured natural frequency."""

    tension_N: float
    mode: int
    frequency_Hz: float


@dataclass(frozen=True)
class FrequencyRowFit:
    tension_N: float
    mode: int
    frequency_Hz: float
    model_Hz: float
    calibration: bool

    @property
    def error_pct(self) -> float:
        """(measured - model)/measured [%] (the paper's sign: negative = model high)."""
        return 100.0 * (self.frequency_Hz - self.model_Hz) / self.frequency_Hz

    def as_dict(self) -> dict:
        return {"tension_N": self.tension_N, "mode": self.mode, "frequency_Hz": self.frequency_Hz,
                "model_frequency_Hz": self.model_Hz, "error_pct": self.error_pct,
                "used_for": "calibration" if self.calibration else "prediction"}


@dataclass(frozen=True)
class FrequencyFitResult:
    """Outcome of :func:`fit_frequency_table`.

    Attributes
    ----------
    design : fitted design (at the first table tension)
    parameters : {name: (value, std, unit)}
    rows : every table row with the fitted model frequency and whether it was calibrated on
    calibrate_on_N : tensions whose rows were fitted
    tension_scale, tension_offset_N : the tension map in use
    """

    design: StripDesign
    parameters: dict[str, tuple[float, float, str]]
    rows: tuple[FrequencyRowFit, ...]
    calibrate_on_N: tuple[float, ...]
    tension_scale: float
    tension_offset_N: float
    n_elements: int

    def worst_error_pct(self, which: str = "all") -> float:
        """Largest |error| [%] over 'all', 'calibration' or 'prediction' rows (NaN if none)."""
        sel = [r for r in self.rows if which == "all" or (r.calibration == (which == "calibration"))]
        return max((abs(r.error_pct) for r in sel), default=float("nan"))

    def as_dict(self) -> dict:
        return {"parameters": {n: {"value": v, "std": s, "unit": u} for n, (v, s, u) in self.parameters.items()},
                "modes": [r.as_dict() for r in self.rows],
                "calibrate_on_N": list(self.calibrate_on_N),
                "worst_error_pct": {"all": self.worst_error_pct("all"),
                                    "calibration": self.worst_error_pct("calibration"),
                                    "prediction": self.worst_error_pct("prediction")},
                "n_elements": self.n_elements}


def read_frequency_csv(path: str | Path) -> tuple[FrequencyEntry, ...]:
    """Rows of a CSV with columns ``tension_N,mode,frequency_Hz`` ('#' lines are comments).

    Also accepts the packaged Table 2 layout, whose measured column is ``experiment_Hz``.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read the frequency table ({exc})") from exc
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    cols = [c.strip() for c in (reader.fieldnames or [])]
    fcol = "frequency_Hz" if "frequency_Hz" in cols else ("experiment_Hz" if "experiment_Hz" in cols else None)
    if "tension_N" not in cols or "mode" not in cols or fcol is None:
        raise DataFormatError(f"{path}: expected columns tension_N,mode,frequency_Hz, found {','.join(cols)}")
    out = []
    for n, rec in enumerate(reader, start=2):
        rec = {k.strip(): (v or "").strip() for k, v in rec.items() if k is not None}
        try:
            entry = FrequencyEntry(float(rec["tension_N"]), int(rec["mode"]), float(rec[fcol]))
        except ValueError as exc:
            raise DataFormatError(f"{path}: data line {n}: cannot read {rec} ({exc})") from exc
        if not (entry.tension_N > 0 and entry.mode >= 1 and entry.frequency_Hz > 0):
            raise DataFormatError(f"{path}: data line {n}: tension, mode and frequency must be positive, got {rec}")
        out.append(entry)
    if not out:
        raise DataFormatError(f"{path}: no frequency rows")
    return tuple(out)


def paper_table() -> tuple[FrequencyEntry, ...]:
    """The paper's measured frequencies (Table 2 and the 10.5 N peaks) as entries."""
    from labstand.model.paper import paper_frequencies

    return tuple(FrequencyEntry(r.tension_N, r.mode, r.experiment_Hz) for r in paper_frequencies())


def _split_free(free: Iterable[str]) -> tuple[list[str], list[str]]:
    design_names, table_names = [], []
    for item in free:
        key = item.strip()
        if not key:
            continue
        key = TABLE_ALIASES.get(key, key)
        if key in TABLE_PARAMETERS:
            table_names.append(key)
            continue
        key = canonical_name(key)
        if key == "tension_N":
            raise ConfigError("a frequency table has its own tension per row; free 'tension_scale' or "
                              "'tension_offset_N' instead", key="free", value=item,
                              allowed=", ".join(list(TABLE_PARAMETERS) + [n for n in PARAMETERS if n != "tension_N"]))
        if key == "actuator_scale":
            raise ConfigError("natural frequencies do not depend on the actuator gain", key="free", value=item)
        if key not in design_names:
            design_names.append(key)
    return design_names, table_names


#: A second start for the lead wires' spring [N/m], the ~1 cm of free 30 AWG wire of PatchDesign's
#: docstring, rounded down. From no spring at all (its lower bound) the fit stays at a local minimum:
#: a spring first raises mode 1 at every tension, before the patch has moved to make room for it.
LEAD_WIRE_START_N_M = 50.0


def _starts(theta0: np.ndarray, design_names: Sequence[str], vec: ParameterVector) -> list[np.ndarray]:
    """Where the search starts: the design; and, when the lead wires are free from no spring, there
    with the spring at LEAD_WIRE_START_N_M too (the better of the two fits is kept)."""
    starts = [theta0]
    name = "lead_wire_stiffness_N_m"
    if name in design_names:
        k = design_names.index(name)
        if vec.to_values(theta0[:len(design_names)])[k] == 0.0:
            values = list(vec.to_values(theta0[:len(design_names)]))
            values[k] = LEAD_WIRE_START_N_M
            other = theta0.copy()
            other[:len(design_names)] = vec.to_vector(values)
            starts.append(other)
    return starts


def fit_frequency_table(entries: Sequence[FrequencyEntry], *, free: Sequence[str] | str = DEFAULT_FREE,
                        calibrate_on: Sequence[float] | None = None, design: StripDesign | None = None,
                        n_elements: int = 64, bounds: Mapping[str, tuple[float, float]] | None = None,
                        ) -> FrequencyFitResult:
    """Fit free parameters to measured natural frequencies at several tensions.

    Parameters
    ----------
    entries : measured (tension_N, mode, frequency_Hz) rows
    free : design parameter names/aliases, plus optionally ``tension_scale``, ``tension_offset_N``
    calibrate_on : tensions [N] whose rows are fitted (matched within 0.01 N); None = all rows
    design : starting design (its tension is replaced by each row's)
    n_elements : model mesh
    bounds : {name: (lower, upper)} overriding defaults

    Returns
    -------
    FrequencyFitResult
    """
    design = design or StripDesign()
    names = free.split(",") if isinstance(free, str) else list(free)
    design_names, table_names = _split_free(names)
    entries = tuple(entries)
    tensions = sorted({e.tension_N for e in entries})
    if calibrate_on is None:
        cal_T = tuple(tensions)
    else:
        cal_T = tuple(float(t) for t in calibrate_on)
        for t in cal_T:
            if not any(abs(t - e) <= 0.01 for e in tensions):
                raise ConfigError("no table rows at this tension", key="calibrate_on", value=t,
                                  allowed=", ".join(f"{e:g}" for e in tensions))
    is_cal = np.array([any(abs(e.tension_N - t) <= 0.01 for t in cal_T) for e in entries])
    vec = ParameterVector(design, design_names, bounds)
    given = dict(bounds or {})
    tparams = []
    for n in table_names:
        unit, is_log, scale, (lo, hi), start = TABLE_PARAMETERS[n]
        lo, hi = given.get(n, (lo, hi))
        tparams.append((n, unit, is_log, scale, lo, hi, start))

    def t_to(th_t: np.ndarray) -> tuple[float, float]:
        scale_, offset = 1.0, 0.0
        for (n, _, is_log, sc, *_), t in zip(tparams, th_t):
            v = float(np.exp(t) if is_log else t * sc)
            if n == "tension_scale":
                scale_ = v
            else:
                offset = v
        return scale_, offset

    def t_vec(values: Sequence[float]) -> np.ndarray:
        return np.array([np.log(v) if p[2] else v / p[3] for p, v in zip(tparams, values)])

    n_d = len(design_names)
    theta0 = np.concatenate([vec.to_vector(vec.initial), t_vec([p[6] for p in tparams])])
    lo_d, hi_d = vec.bounds_vector()
    lo = np.concatenate([lo_d, t_vec([p[4] for p in tparams])])
    hi = np.concatenate([hi_d, t_vec([p[5] for p in tparams])])
    n_max = max(e.mode for e in entries)

    def model_rows(theta: np.ndarray, which: np.ndarray) -> np.ndarray:
        d = vec.design(theta[:n_d])
        scale_, offset = t_to(theta[n_d:])
        out = np.full(len(entries), np.nan)
        for t in sorted({e.tension_N for e, w in zip(entries, which) if w}):
            omega, _ = StripModel(d.with_tension(scale_ * t + offset), n_elements).undamped_modes(n_max)
            f = omega / (2 * np.pi)
            for i, e in enumerate(entries):
                if which[i] and e.tension_N == t:
                    out[i] = f[e.mode - 1]
        return out

    f_meas = np.array([e.frequency_Hz for e in entries])

    def residual(theta: np.ndarray) -> np.ndarray:
        return (model_rows(theta, is_cal)[is_cal] - f_meas[is_cal]) / f_meas[is_cal]

    n_free = theta0.size
    if n_free:
        from scipy.optimize import least_squares  # imported here: an FRF fit never needs scipy.optimize

        sol = None
        for start in _starts(theta0, design_names, vec):
            trial = least_squares(residual, start, bounds=(lo, hi), diff_step=1e-6, x_scale=1.0)
            if sol is None or trial.cost < sol.cost:
                sol = trial
        theta = sol.x
        dof = max(int(is_cal.sum()) - n_free, 0)
        J = sol.jac
        # with as many rows as parameters the fit is exact and the scatter unknown: no std
        s2 = float(2 * sol.cost / dof) if dof else float("nan")
        cov = s2 * np.linalg.pinv(J.T @ J)
    else:
        theta, cov = theta0, np.zeros((0, 0))
    std_d = vec.std_values(theta[:n_d], cov[:n_d, :n_d]) if n_d else np.zeros(0)
    params: dict[str, tuple[float, float, str]] = {}
    for p, v, s in zip(vec.params, vec.to_values(theta[:n_d]), std_d):
        params[p.name] = (float(v), float(s), p.unit)
    for k, (n, unit, is_log, sc, *_ ) in enumerate(tparams):
        t = theta[n_d + k]
        var = float(cov[n_d + k, n_d + k]) if cov.size else 0.0
        v = float(np.exp(t) if is_log else t * sc)
        std = (v if is_log else sc) * np.sqrt(max(var, 0.0)) if np.isfinite(var) else float("nan")
        params[n] = (v, float(std), unit)
    f_model = model_rows(theta, np.ones(len(entries), bool))
    rows = tuple(FrequencyRowFit(e.tension_N, e.mode, e.frequency_Hz, float(fm), bool(c))
                 for e, fm, c in zip(entries, f_model, is_cal))
    scale_, offset = t_to(theta[n_d:])
    result = FrequencyFitResult(design=vec.design(theta[:n_d]), parameters=params, rows=rows,
                                calibrate_on_N=cal_T, tension_scale=scale_, tension_offset_N=offset,
                                n_elements=n_elements)
    log.info("frequency fit on %s N: %s, worst error %.2f %% (prediction %.2f %%)", cal_T, params,
             result.worst_error_pct("calibration"), result.worst_error_pct("prediction"))
    return result


__all__ = ["DEFAULT_FREE", "FrequencyEntry", "FrequencyFitResult", "FrequencyRowFit",
           "TABLE_PARAMETERS", "fit_frequency_table", "paper_table", "read_frequency_csv"]
