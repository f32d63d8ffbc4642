"""The report's figures, as SVG text (:mod:`labstand.svgchart`): data in, one ``<svg>`` element out.

Every function takes data and returns the SVG of one figure (so that it can run in a worker process,
:mod:`labstand.report.render`); every figure has a title and axis labels with units. Positions are
shown in mm. The page embeds the SVG as it is, and the browser draws it: a figure costs milliseconds
here instead of the 0.1-1 s matplotlib's Agg canvas took (``bench/bench_report.py``).

Element ids inside a figure start with :data:`ID_PREFIX`; the page replaces it with the figure's own
name, so that several figures on one page never share a clip path.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from labstand.svgchart import TAB10, Panel, chart, colors, db, db_limits, matrix_panel

log = logging.getLogger(__name__)

STATUS_COLORS = {"ok": "#1a7f37", "retried": "#e0a800", "failed": "#c62828"}
#: Stands for the figure's name in its element ids until the page embeds it.
ID_PREFIX = "labstand-figure-id"

WIDTH = 900.0
LEFT, RIGHT, TOP = 80.0, 24.0, 32.0
#: Space under a panel with tick labels and an x label / with nothing / between stacked panels [px].
BOTTOM, GAP = 48.0, 14.0
GREY = "#7f7f7f"


def _stack(heights: Sequence[float], *, right: float = RIGHT, width: float = WIDTH) -> tuple[list[tuple], float]:
    """Boxes (x, y, w, h) of panels stacked on one x axis, and the figure's height."""
    boxes, y = [], TOP
    for h in heights:
        boxes.append((LEFT, y, width - LEFT - right, h))
        y += h + GAP
    return boxes, y - GAP + BOTTOM


def _svg(panels: Sequence[Panel], height: float, title: str, *, width: float = WIDTH) -> str:
    return chart(panels, width, height, element_id=ID_PREFIX, label=title)


def _band(f_Hz: np.ndarray, f_max_Hz: float | None) -> np.ndarray:
    return np.ones(f_Hz.shape, bool) if f_max_Hz is None else f_Hz <= f_max_Hz


def _xlim(values: np.ndarray) -> tuple[float, float]:
    finite = np.asarray(values, dtype=float)[np.isfinite(values)]
    return (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)


def _frf_panels(f_Hz: np.ndarray, levels: Sequence[np.ndarray], with_coherence: bool, title: str,
                ylabel: str) -> list[Panel]:
    boxes, _ = _stack([260.0, 120.0] + ([120.0] if with_coherence else []))
    xlim = (float(f_Hz[0]), float(f_Hz[-1])) if f_Hz.size > 1 else (0.0, 1.0)
    mag = Panel(*boxes[0], xlim, db_limits(list(levels)), ylabel=ylabel, title=title, xtick_labels=False)
    phase = Panel(*boxes[1], xlim, (-185.0, 185.0), ylabel="phase [deg]", yticks=[-180, -90, 0, 90, 180],
                  xtick_labels=not with_coherence, xlabel="" if with_coherence else "frequency [Hz]")
    panels = [mag, phase]
    if with_coherence:
        panels.append(Panel(*boxes[2], xlim, (0.0, 1.05), ylabel="coherence [1]", yticks=[0, 0.25, 0.5, 0.75, 1.0],
                            xlabel="frequency [Hz]"))
    return panels


def _height(n_small: int) -> float:
    return _stack([260.0] + [120.0] * n_small)[1]


def frf_overlay(f_Hz: np.ndarray, H: np.ndarray, coherence: np.ndarray | None, labels: Sequence[str],
                title: str, *, response_unit: str = "m/s", drive_unit: str = "V",
                f_max_Hz: float | None = None) -> str:
    """Magnitude [dB re 1 unit], phase [deg] and coherence of several FRFs overlaid (paper Figure 5).

    Parameters
    ----------
    f_Hz : ndarray, shape (n_f,)
    H : ndarray of complex, shape (n_curves, n_f)
    coherence : ndarray, shape (n_curves, n_f), or None
    labels : one per curve (a legend for up to 10 curves, else a note of the colour order)
    """
    band = _band(f_Hz, f_max_Hz)
    f, H = np.asarray(f_Hz)[band], np.asarray(H)[:, band]
    levels = [db(h) for h in H]
    panels = _frf_panels(f, levels, coherence is not None, title, f"|H| [dB re 1 ({response_unit})/{drive_unit}]")
    palette = colors(H.shape[0])
    for i, (h, level, color) in enumerate(zip(H, levels, palette)):
        panels[0].line(f, level, color, width=0.8, label=labels[i])
        panels[1].line(f, np.degrees(np.angle(h)), color, width=0.6, label=labels[i])
        if coherence is not None:
            panels[2].line(f, np.asarray(coherence)[i, band], color, width=0.6, label=labels[i])
    if H.shape[0] <= 10:
        panels[0].legend([(c, "", str(label)) for c, label in zip(palette, labels)])
    else:
        panels[0].text(0.01, 0.03, f"{H.shape[0]} curves, colour from {labels[0]} (violet) to {labels[-1]} (yellow)")
    return _svg(panels, _height(len(panels) - 1), title)


def frf_vs_model(f_Hz: np.ndarray, H_meas: np.ndarray, coherence: np.ndarray | None,
                 models: Sequence[tuple[str, np.ndarray]], title: str, *, f_max_Hz: float | None = None) -> str:
    """One measured FRF against model curves ``(label, H)``: magnitude [dB re 1 (m/s)/V], phase [deg],
    coherence (paper Figure 6)."""
    band = _band(f_Hz, f_max_Hz)
    f = np.asarray(f_Hz)[band]
    curves = [("measured", np.asarray(H_meas)[band], TAB10[0], "", 1.0)]
    for (label, H_model), (color, dash) in zip(models, ((TAB10[3], "--"), (TAB10[2], ":"), (TAB10[4], "-."))):
        curves.append((label, np.asarray(H_model)[band], color, dash, 1.1))
    panels = _frf_panels(f, [db(h) for _, h, _, _, _ in curves], coherence is not None, title, "|H| [dB re 1 (m/s)/V]")
    for label, h, color, dash, width in curves:
        panels[0].line(f, db(h), color, width=width, dash=dash, label=label)
        panels[1].line(f, np.degrees(np.angle(h)), color, width=0.8 * width, dash=dash, label=label)
    if coherence is not None:
        panels[2].line(f, np.asarray(coherence)[band], TAB10[0], width=0.8)
    panels[0].legend([(color, dash, label) for label, _, color, dash, _ in curves])
    return _svg(panels, _height(len(panels) - 1), title)


def mode_shapes(x_dense_m: np.ndarray, fe_dense: np.ndarray, x_points_m: np.ndarray, measured: np.ndarray,
                fe_f_Hz: np.ndarray, measured_f_Hz: np.ndarray, mac_diagonal: np.ndarray, title: str,
                *, length_m: float) -> str:
    """Measured (markers) and FE (lines) mode shapes along the strip, one panel per mode (Figures 7/8).

    Shapes are normalised to unit maximum |.|, dimensionless; x in mm from the left grip.
    """
    n = fe_dense.shape[1]
    boxes, height = _stack([150.0] * n)
    panels = []
    for k, box in enumerate(boxes):
        panel = Panel(*box, (0.0, 1e3 * length_m), (-1.15, 1.15), ylabel=f"mode {k + 1} [1]",
                      title=title if k == 0 else "", xtick_labels=k == n - 1,
                      xlabel="x from left grip [mm]" if k == n - 1 else "")
        panel.hline(0.0, "#000", width=0.5)
        panel.line(1e3 * np.asarray(x_dense_m), fe_dense[:, k], TAB10[3], width=1.2, label=f"FE {fe_f_Hz[k]:.1f} Hz")
        rows = [(TAB10[3], "", f"FE {fe_f_Hz[k]:.1f} Hz")]
        if k < measured.shape[1]:
            text = f"measured {measured_f_Hz[k]:.1f} Hz, MAC {mac_diagonal[k]:.3f}"
            panel.markers(1e3 * np.asarray(x_points_m), measured[:, k], TAB10[0], radius=3.5, label=text)
            rows.append((TAB10[0], "", text, "circle"))
        panel.legend(rows)
        panels.append(panel)
    return _svg(panels, height, title)


def mac_matrix(M: np.ndarray, title: str, *, row_label: str = "measured mode", col_label: str = "FE mode") -> str:
    """MAC values [1] as coloured cells (white 0 to blue 1) with the numbers written in."""
    M = np.asarray(M, dtype=float)
    size = min(60.0 * max(M.shape), 420.0)
    panel = matrix_panel(LEFT, TOP, size, M.shape, title=title, xlabel=col_label, ylabel=row_label)
    panel.cells(M)
    return _svg([panel], TOP + panel.height + BOTTOM, title, width=LEFT + max(panel.width, 280.0) + RIGHT)


def frequency_vs_tension(measured: Sequence[tuple[float, int, float]], model_T_N: np.ndarray,
                         model_f_Hz: np.ndarray, paper: Sequence[tuple[float, int, float]], title: str) -> str:
    """Natural frequencies [Hz] against tension [N]: this session (filled), the paper's experiment
    (open squares), this FE model (lines). ``measured``/``paper`` rows are (tension_N, mode, f_Hz);
    ``model_f_Hz`` has shape (len(model_T_N), n_modes)."""
    boxes, height = _stack([380.0])
    values = [f for _, _, f in measured] + [f for _, _, f in paper] + list(np.ravel(model_f_Hz))
    hi = _xlim(np.asarray(values))[1]
    tensions = [t for t, _, _ in measured] + [t for t, _, _ in paper] + list(model_T_N)
    t_lo, t_hi = _xlim(np.asarray(tensions))
    panel = Panel(*boxes[0], (t_lo - 0.2, t_hi + 0.2), (0.0, 1.08 * hi), ylabel="natural frequency [Hz]",
                  xlabel="tension [N]", title=title)
    rows = []
    for k in range(model_f_Hz.shape[1]):
        color = TAB10[k % 10]
        panel.line(model_T_N, model_f_Hz[:, k], color, label=f"FE mode {k + 1}")
        rows.append((color, "", f"FE mode {k + 1}"))
        pts = [(t, f) for t, m, f in measured if m == k + 1]
        if pts:
            panel.markers(*map(np.array, zip(*pts)), color, radius=4.0, label=f"this session, mode {k + 1}")
            rows.append((color, "", f"this session, mode {k + 1}", "circle"))
        ref = [(t, f) for t, m, f in paper if m == k + 1]
        if ref:
            panel.markers(*map(np.array, zip(*ref)), color, radius=4.0, hollow=True, shape="square",
                          label=f"paper Table 2, mode {k + 1}")
            rows.append((color, "", f"paper Table 2, mode {k + 1}", "square"))
    panel.legend(rows, corner="upper left")
    return _svg([panel], height, title)


def tension_history(series: Sequence[tuple[str, np.ndarray, np.ndarray, float]], title: str) -> str:
    """Load-cell readings [N] against time since session start [min]; series are
    (block, t_min, tension_N, nominal_N)."""
    boxes, height = _stack([260.0])
    t_all = np.concatenate([np.asarray(t, dtype=float) for _, t, _, _ in series] or [np.zeros(1)])
    v_all = np.concatenate([np.asarray(v, dtype=float) for _, _, v, _ in series] + [np.array([n for *_, n in series])])
    v_lo, v_hi = _xlim(v_all) if v_all.size else (0.0, 1.0)
    pad = max(0.05 * (v_hi - v_lo), 0.02)
    t_lo, t_hi = _xlim(t_all)
    t_pad = 0.02 * (t_hi - t_lo) if t_hi > t_lo else 0.5
    panel = Panel(*boxes[0], (t_lo - t_pad, t_hi + t_pad), (v_lo - pad, v_hi + pad), ylabel="tension [N]",
                  xlabel="time since session start [min]", title=title)
    rows = []
    for i, (block, t_min, tension_N, nominal_N) in enumerate(series):
        color = TAB10[i % 10]
        panel.markers(np.asarray(t_min), np.asarray(tension_N), color, radius=2.0, shape="dot", label=f"{block} readings")
        rows.append((color, "", f"{block} readings", "circle"))
        if len(t_min):
            panel.hline(nominal_N, color, dash="--", width=0.8, x_range=(float(np.min(t_min)), float(np.max(t_min))))
            rows.append((color, "--", f"{block} nominal {nominal_N:g} N"))
    panel.legend(rows)
    return _svg([panel], height, title)


def point_quality(x_m: np.ndarray, gate_metric: np.ndarray, statuses: Sequence[str], retries: np.ndarray,
                  title: str, *, threshold: float | None = None, metric_label: str = "gate coherence [1]") -> str:
    """The quality gate's own coherence metric [1] per point, coloured by status, with the gate's threshold
    drawn across, and the retry count [-] below; x in mm."""
    x_mm = 1e3 * np.asarray(x_m, dtype=float)
    width = 0.6 * (float(np.min(np.diff(np.sort(x_mm)))) if len(x_mm) > 1 else 10.0)
    lo, hi = _xlim(x_mm)
    xlim = (lo - width, hi + width)
    fills = [STATUS_COLORS.get(s, GREY) for s in statuses]
    boxes, height = _stack([240.0, 110.0])
    coh = Panel(*boxes[0], xlim, (0.0, 1.05), ylabel=metric_label, title=title, xtick_labels=False)
    coh.bars(x_mm, np.nan_to_num(np.asarray(gate_metric, dtype=float), nan=0.0), width, fills)
    rows = [(color, "", status, "bar") for status, color in STATUS_COLORS.items()]
    if threshold is not None:
        coh.hline(threshold, "#000", dash="--")
        rows.append(("#000", "--", f"gate threshold {threshold:g}"))
    coh.legend(rows, corner="lower right")
    retries = np.asarray(retries, dtype=float)
    top = max(float(np.nanmax(retries)) if retries.size else 0.0, 1.0)
    ret = Panel(*boxes[1], xlim, (0.0, 1.1 * top), ylabel="retries [-]", xlabel="x from left grip [mm]",
                yticks=[v for v in range(int(top) + 1)] if top <= 6 else None)
    ret.bars(x_mm, retries, width, fills)
    return _svg([coh, ret], height, title)


def _curve_limits(curves: Sequence[np.ndarray]) -> tuple[float, float]:
    lo, hi = _xlim(np.concatenate([np.ravel(y) for y in curves]) if curves else np.zeros(1))
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.05
    return lo - pad, hi + pad


def time_series(t_s: np.ndarray, curves: Sequence[tuple[str, np.ndarray]], title: str, ylabel: str, *,
                ylim: tuple[float, float] | None = None) -> str:
    """Curves against time [s] (``ylabel`` must carry the unit)."""
    boxes, height = _stack([260.0])
    t = np.asarray(t_s, dtype=float)
    panel = Panel(*boxes[0], _xlim(t), ylim if ylim is not None else _curve_limits([y for _, y in curves]),
                  ylabel=ylabel, xlabel="time [s]", title=title)
    palette = colors(len(curves))
    for (label, y), color in zip(curves, palette):
        panel.line(t, np.asarray(y), color, width=0.9, label=label)
    if len(curves) > 1:
        panel.legend([(c, "", label) for (label, _), c in zip(curves, palette)])
    return _svg([panel], height, title)


def time_panels(t_s: np.ndarray, panels: Sequence[tuple[Sequence[tuple[str, np.ndarray]], str, bool]],
                title: str) -> str:
    """Stacked panels against one time axis [s]: each (curves, ylabel with unit, log scale)."""
    boxes, height = _stack([170.0] * len(panels))
    t = np.asarray(t_s, dtype=float)
    out = []
    for k, (box, (curves, ylabel, log_scale)) in enumerate(zip(boxes, panels)):
        last = k == len(panels) - 1
        if log_scale:
            positive = np.concatenate([np.ravel(y)[np.ravel(y) > 0] for _, y in curves] or [np.ones(1)])
            ylim = (float(positive.min()) / 1.5, float(positive.max()) * 1.5) if positive.size else (1e-3, 1.0)
        else:
            ylim = _curve_limits([y for _, y in curves])
        panel = Panel(*box, _xlim(t), ylim, ylog=log_scale, ylabel=ylabel, title=title if k == 0 else "",
                      xtick_labels=last, xlabel="time [s]" if last else "")
        palette = colors(len(curves))
        for (label, y), color in zip(curves, palette):
            panel.line(t, np.asarray(y), color, width=0.8, label=label)
        if len(curves) > 1:
            panel.legend([(c, "", label) for (label, _), c in zip(curves, palette)])
        out.append(panel)
    return _svg(out, height, title)


def bars(labels: Sequence[str], values: np.ndarray, title: str, ylabel: str, *, xlabel: str = "") -> str:
    """A bar chart (``ylabel`` must carry the unit)."""
    values = np.asarray(values, dtype=float)
    boxes, height = _stack([260.0])
    lo, hi = _xlim(np.r_[values, 0.0])
    panel = Panel(*boxes[0], (-0.6, len(values) - 0.4), (min(lo, 0.0), 1.08 * hi if hi > 0 else 1.0), ylabel=ylabel,
                  xlabel=xlabel, title=title, xticks=[(i, str(label)) for i, label in enumerate(labels)])
    panel.bars(np.arange(len(values)), values, 0.8, TAB10[0])
    return _svg([panel], height, title)


def measured_shapes(x_m: np.ndarray, shapes: np.ndarray, f_Hz: Sequence[float], title: str) -> str:
    """Identified real mode shapes [1] against position [mm], one panel per mode (at most 8)."""
    n = min(shapes.shape[1], 8)
    boxes, height = _stack([110.0] * n)
    x_mm = 1e3 * np.asarray(x_m, dtype=float)
    order = np.argsort(x_mm)
    lo, hi = _xlim(x_mm)
    panels = []
    for k, box in enumerate(boxes):
        last = k == n - 1
        panel = Panel(*box, (lo, hi if hi > lo else lo + 1.0), (-1.15, 1.15), ylabel=f"mode {k + 1} [1]",
                      title=title if k == 0 else "", xtick_labels=last, xlabel="x [mm]" if last else "")
        panel.hline(0.0, "#000", width=0.5)
        panel.line(x_mm[order], shapes[order, k], TAB10[0], label=f"{f_Hz[k]:.2f} Hz")
        panel.markers(x_mm[order], shapes[order, k], TAB10[0], radius=3.0)
        panel.legend([(TAB10[0], "", f"{f_Hz[k]:.2f} Hz")])
        panels.append(panel)
    return _svg(panels, height, title)


def stabilization(chart_data, *, identified_Hz: Sequence[float] | None = None,
                  title: str = "LSCF stabilization chart") -> str:
    """Stabilization chart: poles per model order [-] over frequency [Hz], the normalised mode indicator
    (log, right axis) behind them; vertical dotted lines at ``identified_Hz``.

    ``chart_data`` is a :class:`labstand.fit.modal_id.StabilizationChart`. Markers: hollow circle fully
    stable, + stable in frequency only, dot a new pole.
    """
    c = chart_data
    full = c.stable
    freq_only = c.stable_frequency & ~full
    new = ~c.stable_frequency
    mif = np.asarray(c.mif, dtype=float)
    positive = mif[mif > 0]
    y2 = (float(positive.min()), float(positive.max()) * 1.5) if positive.size else (1e-3, 1.0)
    boxes, height = _stack([320.0], right=70.0)
    top = float(np.max(c.order)) if np.size(c.order) else 1.0
    panel = Panel(*boxes[0], tuple(c.band_Hz), (0.0, top + 2.0), ylabel="model order [-]", xlabel="frequency [Hz]",
                  title=title, y2lim=y2, y2log=True, y2label="mode indicator (normalised) [1]")
    panel.line(c.mif_f_Hz, mif, "#4d4d4d", width=0.8, right=True)
    for f in (() if identified_Hz is None else identified_Hz):
        panel.vline(float(f), "#000", dash=":", width=0.6)
    panel.markers(c.frequency_Hz[new], c.order[new], "#999999", radius=2.0, shape="dot", label="new")
    panel.markers(c.frequency_Hz[freq_only], c.order[freq_only], TAB10[0], radius=3.0, shape="plus", label="stable f")
    panel.markers(c.frequency_Hz[full], c.order[full], TAB10[3], radius=3.0, hollow=True, label="stable f, zeta, MPF")
    panel.legend([("#999999", "", "new", "circle"), (TAB10[0], "", "stable f", "plus"),
                  (TAB10[3], "", "stable f, ζ, MPF", "ring")], corner="upper left")
    return _svg([panel], height, title)
