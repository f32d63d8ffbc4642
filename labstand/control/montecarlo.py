"""Monte-Carlo robustness of the LQR design and of the sensor choice to what the strip really is.

The strip's parameters are uncertain: a fit gives each a value and an interval, a campaign of fits gives a
spread over strips and days. A study draws N plants from that (:class:`ParameterPrior`), designs once on the
nominal model, and evaluates the nominal design on every plant:

- LQR (:func:`evaluate_lqr`): stability of the closed loop on the plant's full-order model, the margin
  (decay rate of its slowest pole, -max Re lambda), the settling time and peak voltage of the paper's
  disturbance, the spillover into the first unmodelled modes; optionally the same for a design redone on
  the plant (what re-tuning per strip would buy).
- Sensors (:func:`evaluate_sensors`): the scan point ranked best on the nominal model, and where it ranks on
  each plant (with the score it keeps relative to the plant's own best).

The nominal gain acts on the plant through :func:`labstand.control.lqr.gain_on` (a plant with another patch
position has another mesh). Draws happen up front from one seeded generator, so the samples, and therefore
the results, do not depend on how the evaluation is split over workers.

Fitted parameters searched in log by the fit (scales, damping: :data:`labstand.fit.parameters.PARAMETERS`)
are drawn log-normally with sigma = std/value, which is how the fit propagated their uncertainty; tension
and patch position normally. Parameters are drawn independently (the fit's correlations are not used).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from labstand.control.lqr import LqrDesign, check_full_order, design_lqr, gain_on
from labstand.control.lqg import rank_sensors
from labstand.control.simulate import simulate_disturbance
from labstand.control.study import StudyConfig
from labstand.errors import ConfigError
from labstand.fit.parameters import PARAMETERS, canonical_name
from labstand.model.design import StripDesign
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

DISTRIBUTION_KINDS: dict[str, str] = {
    "normal": "normal:MEAN,STD", "lognormal": "lognormal:MEDIAN,SIGMA_OF_LOG", "uniform": "uniform:LOW,HIGH",
    "fixed": "fixed:VALUE",
}


@dataclass(frozen=True)
class ParameterDistribution:
    """How one strip parameter is drawn (its unit: :data:`labstand.fit.parameters.PARAMETERS`).

    ``kind`` 'normal' (a = mean, b = std), 'lognormal' (a = median, b = sigma of the log), 'uniform'
    (a = low, b = high) or 'fixed' (a = value)."""

    name: str
    kind: str
    a: float
    b: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", canonical_name(self.name))
        key = f"--param {self.name}"
        if self.kind not in DISTRIBUTION_KINDS:
            raise ConfigError("unknown distribution", key=key, value=self.kind,
                              allowed=", ".join(DISTRIBUTION_KINDS.values()))
        a, b = float(self.a), float(self.b)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ConfigError("distribution parameters must be finite", key=key, value=(a, b))
        if self.kind in ("normal", "lognormal") and b < 0:
            raise ConfigError("the spread must not be negative", key=key, value=b, allowed=">= 0")
        if self.kind == "lognormal" and a <= 0:
            raise ConfigError("a log-normal median must be positive", key=key, value=a, allowed="> 0")
        if self.kind == "uniform" and not a < b:
            raise ConfigError("a uniform range needs LOW < HIGH", key=key, value=(a, b))

    @property
    def center(self) -> float:
        """The nominal value: mean, median, mid-range or the fixed value."""
        return 0.5 * (self.a + self.b) if self.kind == "uniform" else self.a

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.kind == "normal":
            return rng.normal(self.a, self.b, n)
        if self.kind == "lognormal":
            return self.a * np.exp(rng.normal(0.0, self.b, n))
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b, n)
        return np.full(n, self.a)

    def text(self) -> str:
        return f"{self.name}={self.kind}:{self.a:g}" + ("" if self.kind == "fixed" else f",{self.b:g}")


def parse_distribution(text: str) -> ParameterDistribution:
    """``NAME=KIND:A[,B]``, e.g. ``tension=normal:10.5,0.1`` or ``actuator=uniform:0.9,1.2``."""
    name, eq, rest = text.partition("=")
    kind, colon, numbers = rest.partition(":")
    allowed = "NAME=" + " | ".join(DISTRIBUTION_KINDS.values()) + " (NAME a fit parameter, e.g. tension)"
    try:
        values = [float(v) for v in numbers.split(",")] if numbers.strip() else []
    except ValueError:
        values = []
    if not (eq and colon and name.strip()) or len(values) != (1 if kind.strip() == "fixed" else 2):
        raise ConfigError("not a parameter distribution", key="--param", value=text, allowed=allowed)
    return ParameterDistribution(name.strip(), kind.strip(), *values)


def fitted_distribution(name: str, value: float, std: float) -> ParameterDistribution:
    """What a fit says of a parameter: log-normal for the parameters it searched in log, else normal;
    fixed when it gave no finite std (an exact fit)."""
    name = canonical_name(name)
    if not math.isfinite(std):
        return ParameterDistribution(name, "fixed", value)
    if PARAMETERS[name].log and value > 0:
        return ParameterDistribution(name, "lognormal", value, abs(std) / value)
    return ParameterDistribution(name, "normal", value, abs(std))


@dataclass(frozen=True)
class ParameterPrior:
    """A mixture over fits: each sample takes one fit (a component, uniformly) and draws its parameters
    from that fit's distributions; ``overrides`` replace a parameter's distribution in every component.

    With one fit this is just that fit's intervals; with a campaign's fits it is the spread over strips
    and days as well as each fit's own uncertainty."""

    components: tuple[tuple[ParameterDistribution, ...], ...] = ()
    overrides: tuple[ParameterDistribution, ...] = ()

    def __post_init__(self) -> None:
        if not self.components and not self.overrides:
            raise ConfigError("nothing to sample: give a fit (--from-fit) or distributions (--param)",
                              key="--from-fit")

    @property
    def names(self) -> tuple[str, ...]:
        found = {d.name for c in self.components for d in c} | {d.name for d in self.overrides}
        return tuple(n for n in PARAMETERS if n in found)

    def _component(self, index: int) -> dict[str, ParameterDistribution]:
        out = {d.name: d for d in self.components[index]} if self.components else {}
        out.update({d.name: d for d in self.overrides})
        return out

    def nominal(self) -> dict[str, float]:
        """Per parameter the median over the components of their centers."""
        comps = [self._component(i) for i in range(max(len(self.components), 1))]
        return {n: float(np.median([c[n].center for c in comps if n in c])) for n in self.names}

    def draw(self, n: int, seed: int | None) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``n`` samples: {parameter: (n,) values} and the (n,) component each came from (0-based)."""
        rng = np.random.default_rng(seed)
        k = max(len(self.components), 1)
        component = rng.integers(0, k, size=int(n)) if k > 1 else np.zeros(int(n), dtype=int)
        values = {name: np.full(int(n), np.nan) for name in self.names}
        for index in range(k):
            chosen = component == index
            dists = self._component(index)
            for name in self.names:  # a fixed order: the same seed gives the same samples
                if name in dists:
                    values[name][chosen] = dists[name].draw(rng, int(chosen.sum()))
        return values, component


def plant_design(values: Mapping[str, float], *, tension_N: float, actuator_scale: float = 1.0) -> StripDesign:
    """StripDesign at ``tension_N`` with the given parameters set, the actuator times ``actuator_scale``.

    Raises ConfigError for a value outside the parameter's physical bounds."""
    design = StripDesign(tension_N=float(tension_N))
    for name, param in PARAMETERS.items():
        if name not in values or not math.isfinite(values[name]):
            continue
        value = float(values[name])
        lo, hi = param.bounds
        if not lo <= value <= hi:
            raise ConfigError("sampled value outside the parameter's physical range", key=name, value=value,
                              allowed=f"{lo:g} .. {hi:g} {param.unit}".strip())
        design = param.set(design, value)
    if design.patch is not None and actuator_scale != 1.0:
        design = replace(design, patch=replace(design.patch,
                                               actuator_scale=design.patch.actuator_scale * float(actuator_scale)))
    return design


def _nan_if_none(value: float | None) -> float:
    return math.nan if value is None else float(value)


def closed_loop_figures(config: StudyConfig, plant: StripModel, design: LqrDesign, gain: np.ndarray,
                        prefix: str = "") -> dict[str, Any]:
    """The figures of merit of ``gain`` (a full-state gain on ``plant``) closed around ``plant``."""
    acting = replace(design, gain_full=gain)
    check = check_full_order(plant, acting, include_open_loop=False)
    spill = check.spillover
    modelled = [m for m in check.modes if m.modelled]
    row = {"stable": bool(check.stable), "max_real_part_1_s": check.max_real_part_1_s,
           "stability_margin_1_s": -check.max_real_part_1_s,
           "closed_loop_damping_ratio_min": min((m.closed_damping_ratio for m in modelled), default=math.nan),
           "spillover_damping_ratio_min": min((m.closed_damping_ratio for m in spill), default=math.nan),
           "spillover_damping_change_min": min((m.closed_damping_ratio - m.open_damping_ratio for m in spill),
                                               default=math.nan)}
    if check.stable:
        sim = simulate_disturbance(plant, acting, t_end_s=config.t_end_s, fs_Hz=config.fs_Hz)
        row.update(settling_time_s=_nan_if_none(sim.settling_time_energy_s()),
                   settling_time_envelope_s=_nan_if_none(sim.settling_time_envelope_s()),
                   peak_voltage_V=sim.peak_voltage_V)
    else:
        row.update(settling_time_s=math.nan, settling_time_envelope_s=math.nan, peak_voltage_V=math.nan)
    return {f"{prefix}{k}": v for k, v in row.items()}


@dataclass(frozen=True)
class Nominal:
    """What every sample is compared with: the nominal design (and model) and the study's settings."""

    config: StudyConfig
    values: Mapping[str, float]
    design: StripDesign
    lqr: LqrDesign | None = None
    best_sensor: int | None = None   # 0-based index into the scan points

    @classmethod
    def build(cls, config: StudyConfig, values: Mapping[str, float], *, lqr: bool, sensors: bool) -> "Nominal":
        design = plant_design(values, tension_N=config.tension_N, actuator_scale=config.actuator_scale)
        model = StripModel(design, int(config.n_elements))
        return cls(config=config, values=dict(values), design=design,
                   lqr=design_lqr(model, config.weights, config.n_modes) if lqr else None,
                   best_sensor=int(rank_sensors(model, n_modes=config.rank_modes).order[0]) if sensors else None)


def evaluate_lqr(nominal: Nominal, values: Mapping[str, float], *, redesign: bool = False,
                 reference: StripModel | None = None) -> dict[str, Any]:
    """The nominal LQR on one sampled plant (and, with ``redesign``, a design of its own: ``redesign_*``).

    ``reference`` is the nominal model (built here if not given)."""
    c = nominal.config
    if nominal.lqr is None:
        raise ConfigError("the nominal has no LQR design", key="study", value="lqr")
    plant = StripModel(plant_design(values, tension_N=c.tension_N, actuator_scale=c.actuator_scale),
                       int(c.n_elements))
    reference = reference or StripModel(nominal.design, int(c.n_elements))
    row = closed_loop_figures(c, plant, nominal.lqr, gain_on(nominal.lqr, reference, plant))
    if redesign:
        own = design_lqr(plant, c.weights, c.n_modes)
        row.update(closed_loop_figures(c, plant, own, own.gain_full, prefix="redesign_"))
    return row


def evaluate_sensors(nominal: Nominal, values: Mapping[str, float]) -> dict[str, Any]:
    """Where the nominal best sensor point ranks on one sampled plant (points 1-based, as users see them)."""
    c = nominal.config
    plant = StripModel(plant_design(values, tension_N=c.tension_N, actuator_scale=c.actuator_scale),
                       int(c.n_elements))
    ranking = rank_sensors(plant, n_modes=c.rank_modes)
    order = [int(i) for i in ranking.order]
    best, chosen = order[0], int(nominal.best_sensor)  # type: ignore[arg-type]
    return {"best_point": best + 1, "best_x_mm": 1e3 * float(ranking.x_m[best]),
            "nominal_best_point": chosen + 1, "nominal_best_rank": order.index(chosen) + 1,
            "nominal_best_score_ratio": float(ranking.score[chosen] / ranking.score[best])
            if ranking.score[best] > 0 else math.nan}


@dataclass(frozen=True)
class SampleChunk:
    """Samples evaluated as one task (so a worker's overhead is paid once per chunk, not per sample)."""

    study: str                         # 'lqr' or 'sensors'
    nominal: Nominal
    samples: tuple[tuple[int, int, tuple[tuple[str, float], ...]], ...]  # (sample, component, values)
    redesign: bool = False

    def __call__(self) -> list[dict[str, Any]]:
        reference = StripModel(self.nominal.design, int(self.nominal.config.n_elements))
        rows = []
        for sample, component, items in self.samples:
            values = dict(items)
            row: dict[str, Any] = {"sample": sample, "fit_row": component, **values, "status": "ok", "error": ""}
            try:
                row.update(evaluate_lqr(self.nominal, values, redesign=self.redesign, reference=reference)
                           if self.study == "lqr" else evaluate_sensors(self.nominal, values))
            except Exception as exc:  # noqa: BLE001 - one bad sample is a row with its error
                row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
            rows.append(row)
        return rows


def chunks(study: str, nominal: Nominal, values: Mapping[str, np.ndarray], component: np.ndarray, *,
           size: int, redesign: bool = False) -> list[SampleChunk]:
    """The samples (1-based numbers; fit rows 1-based) cut into chunks of ``size``."""
    names = list(values)
    n = int(component.size)
    out = []
    for start in range(0, n, max(int(size), 1)):
        stop = min(start + int(size), n)
        out.append(SampleChunk(study=study, nominal=nominal, redesign=redesign, samples=tuple(
            (i + 1, int(component[i]) + 1, tuple((name, float(values[name][i])) for name in names))
            for i in range(start, stop))))
    return out


def evaluate_chunk(chunk: SampleChunk) -> list[dict[str, Any]]:
    """A chunk's rows (what a worker runs)."""
    return chunk()


def summary(rows: Sequence[Mapping[str, Any]], study: str) -> dict[str, Any]:
    """Percentiles (5, 50, 95) of the figures over the samples that were evaluated."""
    ok = [r for r in rows if r.get("status") == "ok"]

    def pct(key: str, where=lambda r: True) -> dict[str, float | None]:
        v = np.array([r[key] for r in ok if where(r) and key in r and r[key] is not None], dtype=float)
        v = v[np.isfinite(v)]
        if not v.size:
            return {"p5": None, "p50": None, "p95": None, "n": 0}
        p5, p50, p95 = np.percentile(v, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "n": int(v.size)}

    out: dict[str, Any] = {"samples": len(rows), "evaluated": len(ok), "failed": len(rows) - len(ok)}
    if study == "lqr":
        stable = [bool(r["stable"]) for r in ok]
        out.update(stable_fraction=float(np.mean(stable)) if stable else None,
                   stability_margin_1_s=pct("stability_margin_1_s"), settling_time_s=pct("settling_time_s"),
                   peak_voltage_V=pct("peak_voltage_V"),
                   spillover_damping_change_min=pct("spillover_damping_change_min"))
        if any("redesign_stable" in r for r in ok):
            out["redesign"] = {"stable_fraction": float(np.mean([bool(r["redesign_stable"]) for r in ok])),
                               "settling_time_s": pct("redesign_settling_time_s"),
                               "peak_voltage_V": pct("redesign_peak_voltage_V")}
    else:
        ranks = np.array([r["nominal_best_rank"] for r in ok], dtype=int)
        best = [int(r["best_point"]) for r in ok]
        out.update(nominal_best_point=int(ok[0]["nominal_best_point"]) if ok else None,
                   nominal_best_still_best_fraction=float(np.mean(ranks == 1)) if ranks.size else None,
                   nominal_best_rank=pct("nominal_best_rank"),
                   nominal_best_score_ratio=pct("nominal_best_score_ratio"),
                   best_point_counts={str(p): best.count(p) for p in sorted(set(best))})
    return out
