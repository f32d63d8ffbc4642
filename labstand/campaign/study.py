"""Monte-Carlo design studies on a campaign's engine: ``labstand study lqr|sensors``.

The prior comes from fits (:func:`prior_from_fit`): a campaign table (every ok row is one fit, and the
samples are a mixture over them), a ``labstand fit --json`` document, or an archive (fitted here, with
``labstand fit``'s defaults); and/or from distributions given by hand. The plants are drawn in this process
from one seeded generator (:meth:`labstand.control.montecarlo.ParameterPrior.draw`), cut into chunks, and the
chunks are evaluated on the same engine as a campaign (serially, on a LocalCluster, or on a cluster). The
physics is :mod:`labstand.control.montecarlo`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labstand.campaign.engine import open_engine
from labstand.campaign.runner import campaign_progress
from labstand.campaign.sources import is_archive
from labstand.campaign.table import frame, read_table, table_format, write_table
from labstand.campaign.tasks import FitTask, failure, fit_row
from labstand.control.montecarlo import (Nominal, ParameterDistribution, ParameterPrior, chunks, evaluate_chunk,
                                         fitted_distribution, summary)
from labstand.control.study import StudyConfig
from labstand.errors import ConfigError, DataFormatError
from labstand.fit.parameters import PARAMETERS

STUDIES = ("lqr", "sensors")
#: Samples per task: big enough that a worker's overhead is small, small enough to spread over the workers.
MAX_CHUNK = 25


@dataclass(frozen=True)
class FitPrior:
    """What the fits say: one set of distributions per fit, and the fits' nominal tensions [N]."""

    components: tuple[tuple[ParameterDistribution, ...], ...]
    tensions_N: tuple[float, ...]
    source: str


def _distributions(row: dict[str, Any]) -> tuple[ParameterDistribution, ...]:
    out = []
    for name in PARAMETERS:
        value = row.get(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            std = row.get(f"{name}_std")
            out.append(fitted_distribution(name, float(value), float(std) if std is not None else math.nan))
    return tuple(out)


def prior_from_fit(source: str | Path) -> FitPrior:
    """The fits in ``source``: a campaign table (.parquet/.csv), a ``labstand fit --json`` file, or an archive.

    Raises
    ------
    DataFormatError
        Nothing fitted in it (no ok row with a fitted parameter).
    """
    path = Path(source)
    if is_archive(path):
        rows = FitTask()(str(path))
    elif path.suffix.lower() == ".json":
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise DataFormatError(f"{path}: not a readable JSON fit document ({exc})") from exc
        if not isinstance(document, dict) or "parameters" not in document:
            raise DataFormatError(f"{path}: not a `labstand fit --json` document (no 'parameters')")
        rows = [{"status": "ok", "tension_nominal_N": document.get("tension_nominal_N"), **fit_row(document)}]
    else:
        table_format(path)
        rows = read_table(path).to_dict("records")
    components, tensions = [], []
    for row in rows:
        if row.get("status") != "ok":
            continue
        dists = _distributions(row)
        if dists:
            components.append(dists)
            tension = row.get("tension_nominal_N")
            if isinstance(tension, (int, float)) and math.isfinite(tension):
                tensions.append(float(tension))
    if not components:
        raise DataFormatError(f"{path}: no successful fit with fitted parameters in it")
    return FitPrior(components=tuple(components), tensions_N=tuple(tensions), source=str(path))


@dataclass(frozen=True)
class StudyOutcome:
    """A study's samples (one row each), the nominal design it judged, and the summary of the figures."""

    study: str
    table: Any
    nominal: Nominal
    prior: ParameterPrior
    summary: dict[str, Any]
    engine: str
    elapsed_s: float
    evaluations_per_s: float


def run_study(study: str, prior: ParameterPrior, config: StudyConfig, *, samples: int, seed: int | None = 0,
              redesign: bool = False, chunk: int | None = None, client: Any = None, workers: int | None = None,
              scheduler: str | None = None, progress: bool = False) -> StudyOutcome:
    """Draw ``samples`` plants from ``prior``, judge the nominal design on each (``study`` 'lqr' or 'sensors').

    ``config`` sets the weights, design modes, elements, record and the base tension and actuator factor the
    sampled parameters act on (parameters not in the prior keep StripDesign's values). The nominal design is
    at the prior's nominal values (the median over its fits). Deterministic for a given ``seed``.
    """
    if study not in STUDIES:
        raise ConfigError("unknown study", key="STUDY", value=study, allowed=", ".join(STUDIES))
    if int(samples) < 1:
        raise ConfigError("the number of samples must be positive", key="--samples", value=samples)
    t0 = time.perf_counter()
    nominal = Nominal.build(config, prior.nominal(), lqr=study == "lqr", sensors=study == "sensors")
    values, component = prior.draw(int(samples), seed)
    rows: list[dict[str, Any]] = []
    with open_engine(client=client, workers=workers, scheduler=scheduler) as engine:
        size = int(chunk) if chunk else max(1, min(MAX_CHUNK, math.ceil(int(samples) / (4 * engine.n_workers))))
        parts = chunks(study, nominal, values, component, size=size, redesign=redesign)
        with campaign_progress(len(parts), enabled=progress, unit="chunk") as done:
            for index, outcome in engine.map_unordered(evaluate_chunk, parts):
                if isinstance(outcome, BaseException):   # the worker died: every sample of the chunk failed
                    outcome = [{"sample": s, "fit_row": c, **dict(v), **failure(outcome)}
                               for s, c, v in parts[index].samples]
                rows += outcome
                done(f"chunk {index + 1}", all(r["status"] == "ok" for r in outcome))
        description = engine.description
    elapsed = time.perf_counter() - t0
    table = frame(rows).sort_values("sample", ignore_index=True)
    evaluations = sum(r.get("status") == "ok" for r in rows) * (2 if redesign and study == "lqr" else 1)
    return StudyOutcome(study=study, table=table, nominal=nominal, prior=prior, summary=summary(rows, study),
                        engine=description, elapsed_s=elapsed, evaluations_per_s=evaluations / elapsed)


def write_outputs(outcome: StudyOutcome, table_path: str | Path, figure_path: str | Path | None) -> None:
    """The samples table (Parquet or CSV, atomically) and the report figure (PNG)."""
    write_table(Path(table_path), outcome.table)
    if figure_path is not None:
        from labstand.report.study import write_study_figure

        names = outcome.prior.names
        write_study_figure(figure_path, outcome.table, outcome.study, names,
                           units={n: PARAMETERS[n].unit for n in names}, nominal=outcome.nominal.values,
                           title=f"{outcome.study} study: {len(outcome.table)} sampled plants")


def nominal_tension(fit: FitPrior | None, given: float | None) -> float:
    """The base tension the sampled parameters act on: given, else the fits' median nominal, else 10.5 N."""
    if given is not None:
        return float(given)
    if fit is not None and fit.tensions_N:
        ordered: Sequence[float] = sorted(fit.tensions_N)
        return float(ordered[len(ordered) // 2])
    return StudyConfig().tension_N
