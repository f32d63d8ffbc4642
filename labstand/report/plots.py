"""The report's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot, no display).

Every function takes data and returns a :class:`matplotlib.figure.Figure` (so that it can run in a
worker process, :mod:`labstand.report.render`); every figure has a title and axis labels with units.
Positions are shown in mm.
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

log = logging.getLogger(__name__)

STATUS_COLORS = {"ok": "#1a7f37", "retried": "#e0a800", "failed": "#c62828"}


def _figure(width_in: float = 9.0, height_in: float = 5.0) -> Figure:
    # fixed margins, not constrained layout: the layout engine costs a second full draw per figure
    fig = Figure(figsize=(width_in, height_in), dpi=90)
    # margins in inches so that labels fit whatever the figure's size
    fig.subplots_adjust(left=0.95 / width_in, right=1 - 0.25 / width_in, top=1 - 0.4 / height_in,
                        bottom=0.6 / height_in, hspace=0.25)
    FigureCanvasAgg(fig)
    return fig


def _db(H: np.ndarray) -> np.ndarray:
    mag = np.abs(H)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mag > 0, 20.0 * np.log10(mag), np.nan)


def _clip_db(ax, level_dB: np.ndarray, span_dB: float = 100.0) -> None:
    """Keep the dB axis to ``span_dB`` below the highest level: a velocity FRF falls to -inf dB at 0 Hz
    and would otherwise squeeze the resonances into the top of the panel."""
    finite = level_dB[np.isfinite(level_dB)]
    if finite.size:
        top = float(finite.max())
        ax.set_ylim(max(float(finite.min()), top - span_dB) - 3.0, top + 5.0)


def frf_overlay(f_Hz: np.ndarray, H: np.ndarray, coherence: np.ndarray | None, labels: Sequence[str],
                title: str, *, response_unit: str = "m/s", drive_unit: str = "V",
                f_max_Hz: float | None = None) -> Figure:
    """Magnitude [dB re 1 unit], phase [deg] and coherence of several FRFs overlaid (paper Figure 5).

    Parameters
    ----------
    f_Hz : ndarray, shape (n_f,)
    H : ndarray of complex, shape (n_curves, n_f)
    coherence : ndarray, shape (n_curves, n_f), or None
    labels : one per curve (a legend is drawn for up to 10 curves, else a colour bar of the index)
    """
    rows = 3 if coherence is not None else 2
    fig = _figure(9.0, 8.0 if rows == 3 else 6.0)
    axes = fig.subplots(rows, 1, sharex=True, height_ratios=[2, 1, 1][:rows])
    n = H.shape[0]
    colors = [f"C{i % 10}" for i in range(n)] if n <= 10 else \
        [tuple(c) for c in colormaps["viridis"](np.linspace(0, 1, n))]
    band = np.ones(f_Hz.shape, bool) if f_max_Hz is None else f_Hz <= f_max_Hz
    for i in range(n):
        axes[0].plot(f_Hz[band], _db(H[i, band]), color=colors[i], lw=0.8, label=labels[i])
        axes[1].plot(f_Hz[band], np.degrees(np.angle(H[i, band])), color=colors[i], lw=0.6)
        if coherence is not None:
            axes[2].plot(f_Hz[band], coherence[i, band], color=colors[i], lw=0.6)
    axes[0].set_ylabel(f"|H| [dB re 1 ({response_unit})/{drive_unit}]")
    _clip_db(axes[0], _db(H[:, band]))
    axes[0].set_title(title)
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_ylim(-185, 185)
    axes[1].set_yticks([-180, -90, 0, 90, 180])
    if coherence is not None:
        axes[2].set_ylabel("coherence [1]")
        axes[2].set_ylim(0, 1.05)
    axes[-1].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if n <= 10:
        axes[0].legend(fontsize=7, ncol=2)
    else:
        axes[0].text(0.01, 0.02, f"{n} curves, colour from {labels[0]} (violet) to {labels[-1]} (yellow)",
                     transform=axes[0].transAxes, fontsize=8)
    return fig


def frf_vs_model(f_Hz: np.ndarray, H_meas: np.ndarray, coherence: np.ndarray | None,
                 models: Sequence[tuple[str, np.ndarray]], title: str, *, f_max_Hz: float | None = None) -> Figure:
    """One measured FRF against model curves ``(label, H)``: magnitude [dB re 1 (m/s)/V], phase [deg],
    coherence (paper Figure 6)."""
    rows = 3 if coherence is not None else 2
    fig = _figure(9.0, 7.0 if rows == 3 else 5.5)
    axes = fig.subplots(rows, 1, sharex=True, height_ratios=[2, 1, 1][:rows])
    band = np.ones(f_Hz.shape, bool) if f_max_Hz is None else f_Hz <= f_max_Hz
    styles = [("C3", "--"), ("C2", ":"), ("C4", "-.")]
    axes[0].plot(f_Hz[band], _db(H_meas[band]), color="C0", lw=1.0, label="measured")
    axes[1].plot(f_Hz[band], np.degrees(np.angle(H_meas[band])), color="C0", lw=0.8)
    for (label, H_model), (color, ls) in zip(models, styles):
        axes[0].plot(f_Hz[band], _db(H_model[band]), color=color, lw=1.1, ls=ls, label=label)
        axes[1].plot(f_Hz[band], np.degrees(np.angle(H_model[band])), color=color, lw=0.9, ls=ls)
    axes[0].set_title(title)
    axes[0].set_ylabel("|H| [dB re 1 (m/s)/V]")
    _clip_db(axes[0], _db(np.vstack([H_meas[band]] + [H[band] for _, H in models])))
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_ylim(-185, 185)
    axes[1].set_yticks([-180, -90, 0, 90, 180])
    if coherence is not None:
        axes[2].plot(f_Hz[band], coherence[band], color="C0", lw=0.8)
        axes[2].set_ylabel("coherence [1]")
        axes[2].set_ylim(0, 1.05)
    axes[-1].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig


def mode_shapes(x_dense_m: np.ndarray, fe_dense: np.ndarray, x_points_m: np.ndarray, measured: np.ndarray,
                fe_f_Hz: np.ndarray, measured_f_Hz: np.ndarray, mac_diagonal: np.ndarray, title: str,
                *, length_m: float) -> Figure:
    """Measured (markers) and FE (lines) mode shapes along the strip, one panel per mode (Figures 7/8).

    Shapes are normalised to unit maximum |.|, dimensionless; x in mm from the left grip.
    """
    n = fe_dense.shape[1]
    fig = _figure(9.0, 2.4 * n + 0.6)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    for k, ax in enumerate(axes):
        ax.plot(1e3 * x_dense_m, fe_dense[:, k], color="C3", lw=1.2, label=f"FE {fe_f_Hz[k]:.1f} Hz")
        if k < measured.shape[1]:
            ax.plot(1e3 * x_points_m, measured[:, k], "o", color="C0", ms=4,
                    label=f"measured {measured_f_Hz[k]:.1f} Hz, MAC {mac_diagonal[k]:.3f}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"mode {k + 1} [1]")
        ax.set_xlim(0, 1e3 * length_m)
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("x from left grip [mm]")
    return fig


def mac_matrix(M: np.ndarray, title: str, *, row_label: str = "measured mode", col_label: str = "FE mode") -> Figure:  # noqa: E501
    """MAC values [1] as a colour map with the numbers written in."""
    fig = _figure(4.8, 4.0)
    ax = fig.subplots()
    image = ax.imshow(M, vmin=0, vmax=1, cmap="Blues")
    for (i, j), value in np.ndenumerate(M):
        ax.text(j, i, f"{value:.2f}", ha="center", va="center", color="white" if value > 0.6 else "black")
    ax.set_xticks(range(M.shape[1]), [str(j + 1) for j in range(M.shape[1])])
    ax.set_yticks(range(M.shape[0]), [str(i + 1) for i in range(M.shape[0])])
    ax.set_xlabel(col_label)
    ax.set_ylabel(row_label)
    ax.set_title(title)
    fig.colorbar(image, ax=ax, label="MAC [1]")
    return fig


def frequency_vs_tension(measured: Sequence[tuple[float, int, float]], model_T_N: np.ndarray,
                         model_f_Hz: np.ndarray, paper: Sequence[tuple[float, int, float]], title: str) -> Figure:
    """Natural frequencies [Hz] against tension [N]: this session (filled), the paper's experiment
    (open), this FE model (lines). ``measured``/``paper`` rows are (tension_N, mode, f_Hz);
    ``model_f_Hz`` has shape (len(model_T_N), n_modes)."""
    fig = _figure(8.0, 5.0)
    ax = fig.subplots()
    for k in range(model_f_Hz.shape[1]):
        color = f"C{k}"
        ax.plot(model_T_N, model_f_Hz[:, k], color=color, lw=1.0, label=f"FE mode {k + 1}")
        pts = [(t, f) for t, m, f in measured if m == k + 1]
        if pts:
            ax.plot(*zip(*pts), "o", color=color, ms=6, label=f"this session, mode {k + 1}")
        ref = [(t, f) for t, m, f in paper if m == k + 1]
        if ref:
            ax.plot(*zip(*ref), "s", mfc="none", color=color, ms=6, label=f"paper Table 2, mode {k + 1}")
    ax.set_xlabel("tension [N]")
    ax.set_ylabel("natural frequency [Hz]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    return fig


def tension_history(series: Sequence[tuple[str, np.ndarray, np.ndarray, float]], title: str) -> Figure:
    """Load-cell readings [N] against time since session start [min]; series are
    (block, t_min, tension_N, nominal_N)."""
    fig = _figure(9.0, 4.0)
    ax = fig.subplots()
    for i, (block, t_min, tension_N, nominal_N) in enumerate(series):
        ax.plot(t_min, tension_N, ".", color=f"C{i % 10}", label=f"{block} readings")
        if len(t_min):
            ax.hlines(nominal_N, np.min(t_min), np.max(t_min), colors=f"C{i % 10}", linestyles="--", lw=0.8,
                      label=f"{block} nominal {nominal_N:g} N")
    ax.set_xlabel("time since session start [min]")
    ax.set_ylabel("tension [N]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def point_quality(x_m: np.ndarray, gate_metric: np.ndarray, statuses: Sequence[str], retries: np.ndarray,
                  title: str, *, threshold: float | None = None, metric_label: str = "gate coherence [1]") -> Figure:
    """The quality gate's own coherence metric [1] per point, coloured by status, with the gate's threshold
    drawn across, and the retry count [-] below; x in mm."""
    fig = _figure(9.0, 5.0)
    ax_coh, ax_ret = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    x_mm = 1e3 * np.asarray(x_m)
    width = 0.6 * (np.min(np.diff(np.sort(x_mm))) if len(x_mm) > 1 else 10.0)
    colors = [STATUS_COLORS.get(s, "grey") for s in statuses]
    coh = np.nan_to_num(np.asarray(gate_metric, dtype=float), nan=0.0)
    ax_coh.bar(x_mm, coh, width=width, color=colors)
    for status, color in STATUS_COLORS.items():
        ax_coh.bar([], [], color=color, label=status)
    if threshold is not None:
        ax_coh.axhline(threshold, color="k", ls="--", lw=1.0, label=f"gate threshold {threshold:g}")
    ax_coh.set_ylim(0, 1.05)
    ax_coh.set_ylabel(metric_label)
    ax_coh.set_title(title)
    ax_coh.legend(fontsize=8, loc="lower right")
    ax_ret.bar(x_mm, retries, width=width, color=colors)
    ax_ret.set_ylabel("retries [-]")
    ax_ret.set_xlabel("x from left grip [mm]")
    for ax in (ax_coh, ax_ret):
        ax.grid(True, alpha=0.3)
    return fig


def time_series(t_s: np.ndarray, curves: Sequence[tuple[str, np.ndarray]], title: str, ylabel: str, *,
                ylim: tuple[float, float] | None = None) -> Figure:
    """Curves against time [s] (``ylabel`` must carry the unit)."""
    fig = _figure(9.0, 4.0)
    ax = fig.subplots()
    if ylim is not None:
        ax.set_ylim(*ylim)
    for label, y in curves:
        ax.plot(t_s, y, lw=0.9, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if len(curves) > 1:
        ax.legend(fontsize=8)
    return fig


def time_panels(t_s: np.ndarray, panels: Sequence[tuple[Sequence[tuple[str, np.ndarray]], str, bool]],
                title: str) -> Figure:
    """Stacked panels against one time axis [s]: each (curves, ylabel with unit, log scale)."""
    fig = _figure(9.0, 2.6 * len(panels) + 0.6)
    axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True))
    for ax, (curves, ylabel, log_scale) in zip(axes, panels):
        for label, y in curves:
            ax.plot(t_s, y, lw=0.8, label=label)
        ax.set_ylabel(ylabel)
        if log_scale:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        if len(curves) > 1:
            ax.legend(fontsize=7)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return fig


def bars(labels: Sequence[str], values: np.ndarray, title: str, ylabel: str, *, xlabel: str = "") -> Figure:
    """A bar chart (``ylabel`` must carry the unit)."""
    fig = _figure(9.0, 4.0)
    ax = fig.subplots()
    ax.bar(range(len(values)), values, color="C0")
    ax.set_xticks(range(len(values)), labels, rotation=45 if len(values) > 8 else 0, fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def measured_shapes(x_m: np.ndarray, shapes: np.ndarray, f_Hz: Sequence[float], title: str) -> Figure:
    """Identified real mode shapes [1] against position [mm], one panel per mode (at most 8)."""
    n = min(shapes.shape[1], 8)
    fig = _figure(9.0, 1.6 * n + 0.8)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    x_mm = 1e3 * np.asarray(x_m, dtype=float)
    order = np.argsort(x_mm)
    for k, ax in enumerate(axes):
        ax.plot(x_mm[order], shapes[order, k], "o-", color="C0", ms=4, lw=1.0, label=f"{f_Hz[k]:.2f} Hz")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"mode {k + 1} [1]")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("x [mm]")
    return fig
