"""The figure of a Monte-Carlo design study (``labstand study``): histograms and margin against each parameter."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from labstand.report.plots import STATUS_COLORS
from labstand.report.raster import agg_figure, png_bytes

#: (column, label with unit) of the histograms, per study.
HISTOGRAMS: dict[str, tuple[tuple[str, str], ...]] = {
    "lqr": (("stability_margin_1_s", "stability margin -max Re(lambda) [1/s]"),
            ("settling_time_s", "settling time (energy < 1 %) [s]"),
            ("peak_voltage_V", "peak PZT voltage [V]")),
    "sensors": (("best_point", "best sensor point on the sampled plant"),
                ("nominal_best_rank", "rank of the nominal best point"),
                ("nominal_best_score_ratio", "its score / the plant's best score")),
}
#: The figure each parameter is plotted against, per study.
AGAINST: dict[str, tuple[str, str]] = {
    "lqr": ("stability_margin_1_s", "margin [1/s]"),
    "sensors": ("nominal_best_score_ratio", "score ratio"),
}


def _column(table, name: str) -> np.ndarray:
    if name not in table:
        return np.array([])
    return np.asarray(table[name].to_numpy(), dtype=float)


def study_figure(table, study: str, parameters: Sequence[str], *, units: Mapping[str, str],
                 nominal: Mapping[str, float], title: str) -> Figure:
    """Top row: histograms of the study's figures over the samples; bottom row: the margin (or the sensor's
    score ratio) against each sampled parameter, unstable plants in red, the nominal value dashed."""
    params = list(parameters) or ["sample"]
    n_cols = max(len(HISTOGRAMS[study]), len(params))
    fig = agg_figure(3.2 * n_cols, 6.4)
    fig.subplots_adjust(hspace=0.55, wspace=0.35)
    fig.suptitle(title)
    stable = np.asarray(table["stable"].to_numpy(), dtype=bool) if "stable" in table else np.ones(len(table), bool)
    for k, (column, label) in enumerate(HISTOGRAMS[study]):
        ax = fig.add_subplot(2, n_cols, k + 1)
        values = _column(table, column)
        values = values[np.isfinite(values)]
        if values.size:
            integer = study == "sensors" and column != "nominal_best_score_ratio"
            bins = np.arange(values.min() - 0.5, values.max() + 1.5) if integer else min(40, max(5, values.size // 5))
            ax.hist(values, bins=bins, color="#4a6fa5")
        else:
            ax.text(0.5, 0.5, "no finite value", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
    against, against_label = AGAINST[study]
    y = _column(table, against)
    for k, name in enumerate(params):
        ax = fig.add_subplot(2, n_cols, n_cols + k + 1)
        x = _column(table, name)
        if x.size and y.size:
            ax.scatter(x[stable], y[stable], s=8, color=STATUS_COLORS["ok"], label="stable")
            if (~stable).any():
                ax.scatter(x[~stable], y[~stable], s=8, color=STATUS_COLORS["failed"], label="unstable")
                ax.legend(fontsize="small")
        if name in nominal:
            ax.axvline(nominal[name], color="k", linestyle="--", linewidth=0.8)
        unit = units.get(name, "")
        ax.set_xlabel(f"{name} [{unit}]" if unit else name)
        ax.set_ylabel(against_label)
    return fig


def write_study_figure(path: str | Path, table, study: str, parameters: Sequence[str], *,
                       units: Mapping[str, str], nominal: Mapping[str, float], title: str) -> Path:
    """:func:`study_figure` written as PNG to ``path``."""
    from labstand.archive.atomic import write_bytes_atomic

    path = Path(path)
    write_bytes_atomic(path, png_bytes(study_figure(table, study, parameters, units=units, nominal=nominal,
                                                    title=title)))
    return path
