"""The live page: one self-contained HTML file (figures inline as SVG), rewritten atomically.

One file, because a browser that reloads while figures are being replaced would otherwise show one
attempt's table beside another attempt's picture; inline figures make every version of the page
whole. The charts are SVG text (:mod:`labstand.svgchart`): a page costs milliseconds, and
:class:`LiveFigures` rebuilds a chart only when what it shows changed (each point's own chart once).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from labstand.archive.atomic import write_bytes_atomic
from labstand import svgchart as svg
from labstand.live import LIVE_DIR, LIVE_FILE
from labstand.live.state import STATUS_COLORS, LiveState, ModeShapesSoFar, PointState

WIDTH = 900.0
LEFT, RIGHT = 70.0, 15.0

_CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 1em auto; max-width: 1400px;
       color: #222; padding: 0 1em; }
h1 { font-size: 140%; margin: .2em 0; } h2 { font-size: 115%; border-bottom: 1px solid #ccc; margin-top: 1.2em; }
.banner { background: #eef4ff; border-left: 4px solid #1f6feb; padding: .4em .8em; }
.banner.final { background: #eaf7ee; border-color: #1a7f37; } .banner.stopped { background: #fff6dd; border-color: #e0a800; }
.grid { display: flex; flex-wrap: wrap; gap: 1em; } .grid figure { flex: 1 1 600px; margin: 0; }
figure svg { border: 1px solid #ddd; background: #fff; } figcaption { font-size: 85%; color: #444; }
.thumbs figure { flex: 0 1 310px; }
table { border-collapse: collapse; font-size: 85%; } th, td { border: 1px solid #ccc; padding: .15em .45em; }
th { background: #eef; } td.num { text-align: right; }
.status-ok { color: #1a7f37; } .status-retried { color: #b26b00; } .status-failed { color: #c62828; font-weight: bold; }
.status-measuring { color: #1f6feb; font-weight: bold; } .status-pending { color: #888; }
"""


def live_page_path(archive_dir: str | Path) -> Path:
    """Where a run's live page is: ``ARCHIVE/live/index.html``."""
    return Path(archive_dir) / LIVE_DIR / LIVE_FILE


def _band(f_Hz: np.ndarray, top_Hz: float) -> np.ndarray:
    return (f_Hz <= top_Hz) & (f_Hz > 0)


def envelope(x: np.ndarray, y: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """About ``2 n_bins`` points keeping each bin's lowest and highest value (peaks survive decimation)."""
    per = -(-x.size // n_bins)
    if per <= 2:
        return x, y
    n = x.size // per * per
    xb, yb = x[:n].reshape(-1, per), np.where(np.isfinite(y[:n]), y[:n], np.nan).reshape(-1, per)
    filled = np.isfinite(yb).any(axis=1)
    lo = np.argmin(np.where(np.isfinite(yb), yb, np.inf), axis=1)
    hi = np.argmax(np.where(np.isfinite(yb), yb, -np.inf), axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.arange(xb.shape[0])
    xs = np.column_stack([xb[rows, first], xb[rows, second]]).ravel()
    ys = np.column_stack([yb[rows, first], yb[rows, second]])
    ys[~filled] = np.nan
    return np.concatenate([xs, x[n:]]), np.concatenate([ys.ravel(), y[n:]])


def frf_chart(element_id: str, f_Hz: np.ndarray, curves: list[tuple[np.ndarray, np.ndarray | None, str, str, str]],
              top_Hz: float, *, phase: bool, title: str, width: float = WIDTH, legend: bool = True,
              bins: int | None = None) -> str:
    """|H| [dB re 1 (m/s)/V] (and phase [deg]) over coherence [1]; curves are (H, coherence, colour, dash, label)."""
    band = _band(f_Hz, top_Hz)
    f = f_Hz[band]
    levels = [svg.db(H[band]) for H, _, _, _, _ in curves]
    plot_w = width - LEFT - RIGHT
    small = width < 500
    h_mag, h_small = (110.0, 50.0) if small else (230.0, 85.0)
    gap = 14.0 if small else 22.0
    y = 30.0 if title else 12.0
    mag = svg.Panel(LEFT, y, plot_w, h_mag, (0.0, top_Hz), svg.db_limits(levels), ylabel="|H| [dB]",
                    title=title, xtick_labels=False)
    panels = [mag]
    y += h_mag + gap
    ph = None
    if phase:
        ph = svg.Panel(LEFT, y, plot_w, h_small, (0.0, top_Hz), (-185.0, 185.0), ylabel="phase [deg]",
                       yticks=[-180, -90, 0, 90, 180], xtick_labels=False)
        panels.append(ph)
        y += h_small + gap
    coh = svg.Panel(LEFT, y, plot_w, h_small, (0.0, top_Hz), (0.0, 1.05), ylabel="coherence [1]",
                    yticks=[0, 0.5, 1], xlabel="frequency [Hz]")
    panels.append(coh)
    for (H, c, color, dash, label), level in zip(curves, levels):
        xs, ys = (f, level) if bins is None else envelope(f, level, bins)
        mag.line(xs, ys, color, dash=dash, label=label, width=0.9)
        if ph is not None:
            ph.line(f, np.degrees(np.angle(H[band])), color, dash=dash, width=0.7, label=label)
        if c is not None:
            xs, ys = (f, c[band]) if bins is None else envelope(f, c[band], bins)
            coh.line(xs, ys, color, width=0.7, label=label)
    rows = [(color, dash, label) for _, _, color, dash, label in curves] if legend else []
    return svg.chart(panels, width, y + h_small + 38.0, element_id=element_id, legend=rows, label=title)


def mode_chart(element_id: str, shapes: ModeShapesSoFar, title: str) -> str:
    plot_w = WIDTH - LEFT - RIGHT
    panels = []
    y = 30.0
    length_mm = 1e3 * shapes.length_m
    for k in range(shapes.measured.shape[1]):
        last = k == shapes.measured.shape[1] - 1
        panel = svg.Panel(LEFT, y, plot_w, 105.0, (0.0, length_mm), (-1.15, 1.15), ylabel="shape [1]",
                          yticks=[-1, 0, 1], xtick_labels=last, xlabel="x from the left grip [mm]" if last else "",
                          title=(f"FE {shapes.fe_f_Hz[k]:.1f} Hz, measured {shapes.measured_f_Hz[k]:.1f} Hz, "
                                 f"MAC {shapes.mac_diagonal[k]:.3f}") if k else
                          f"{title}: FE {shapes.fe_f_Hz[k]:.1f} Hz, measured {shapes.measured_f_Hz[k]:.1f} Hz, "
                          f"MAC {shapes.mac_diagonal[k]:.3f}")
        panel.line(1e3 * shapes.fe_x_m, shapes.fe_dense[:, k], "#d62728", width=1.2, label="FE")
        panel.markers(1e3 * shapes.x_m, shapes.measured[:, k], "#1f77b4", label="measured")
        panels.append(panel)
        y += 105.0 + 30.0
    return svg.chart(panels, WIDTH, y + 10.0, element_id=element_id, label=title,
                     legend=[("#d62728", "", "FE model"), ("#1f77b4", "", "measured (markers)")])


def tension_chart(element_id: str, series: list[tuple[str, np.ndarray, np.ndarray, float]]) -> str:
    t_all = np.concatenate([t for _, t, _, _ in series])
    v_all = np.concatenate([v for _, _, v, _ in series] + [np.array([n for _, _, _, n in series])])
    lo, hi = float(v_all.min()), float(v_all.max())
    pad = max(0.05, 0.1 * (hi - lo))
    panel = svg.Panel(LEFT, 30.0, WIDTH - LEFT - RIGHT, 200.0, (0.0, max(float(t_all.max()), 1e-3) * 1.02),
                      (lo - pad, hi + pad), ylabel="tension [N]", xlabel="time since the session started [min]",
                      title="Load-cell tension [N] before and after every attempt; dashed: nominal")
    legend = []
    for (block, t, v, nominal), color in zip(series, svg.colors(len(series))):
        panel.markers(t, v, color, radius=2.5, label=block)
        panel.line(np.array([t.min(), t.max()]), np.array([nominal, nominal]), color, dash="60,40", width=1.0)
        legend.append((color, "", f"{block} (nominal {nominal:g} N)"))
    return svg.chart([panel], WIDTH, 270.0, element_id=element_id, legend=legend, label="tension history")


class LiveFigures:
    """Charts of the live page, each rebuilt only when its inputs changed."""

    def __init__(self) -> None:
        self._cache: dict[str, tuple[Any, str | None]] = {}

    def get(self, name: str, key: Any, draw: Callable[[], str | None]) -> str | None:
        cached = self._cache.get(name)
        if cached is not None and cached[0] == key:
            return cached[1]
        text = draw()
        self._cache[name] = (key, text)
        return text


def _hms(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "—"
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def _fmt(value: float, digits: int = 3) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _e(text: Any) -> str:
    return html.escape(str(text))


def _figure(element_id: str, chart: str | None, caption: str, **data: Any) -> str:
    if chart is None:
        return ""
    attrs = "".join(f' data-{k}="{_e(v)}"' for k, v in data.items())
    return f'<figure id="{_e(element_id)}"{attrs}>{chart}<figcaption>{_e(caption)}</figcaption></figure>'



def _strip_map(state: LiveState, block: str) -> str:
    """The points along the strip as an inline SVG, coloured by status (no figure to draw)."""
    length_mm = 1e3 * state.strip_length_m
    width, pad = 900.0, 20.0
    scale = (width - 2 * pad) / length_mm
    marks = [f'<line x1="{pad}" y1="30" x2="{width - pad}" y2="30" stroke="#555" stroke-width="3"/>']
    for p in state.block_points(block):
        cx = pad + scale * 1e3 * p.x_m
        r = 8 if p.status == "measuring" else 6
        marks.append(f'<circle cx="{cx:.1f}" cy="30" r="{r}" fill="{STATUS_COLORS.get(p.status, "grey")}">'
                     f"<title>point {p.point_number}, x = {1e3 * p.x_m:.1f} mm: {_e(p.status)}</title></circle>"
                     f'<text x="{cx:.1f}" y="54" font-size="10" text-anchor="middle">{p.point_number}</text>')
    marks.append(f'<text x="{pad}" y="12" font-size="10">left grip, x = 0 mm</text>'
                 f'<text x="{width - pad}" y="12" font-size="10" text-anchor="end">x = {length_mm:.0f} mm</text>')
    return (f'<svg id="strip-{_e(block)}" viewBox="0 0 {width:.0f} 60" width="100%" style="max-width:{width:.0f}px"'
            f' role="img" aria-label="points of {_e(block)} along the strip">{"".join(marks)}</svg>')


def _points_table(state: LiveState, block: str) -> str:
    rows = ["<tr><th>point</th><th>x [mm]</th><th>status</th><th>attempts</th><th>min coherence [1]</th>"
            "<th>tension [N]</th><th>reason</th></tr>"]
    for p in state.block_points(block):
        tension = 0.5 * (p.tension_before_N + p.tension_after_N)
        rows.append(f'<tr id="point-{_e(block)}-{p.point_number}" data-point="{p.point_number}" '
                    f'data-status="{_e(p.status)}"><td class="num">{p.point_number}</td>'
                    f'<td class="num">{1e3 * p.x_m:.1f}</td><td class="status-{_e(p.status)}">{_e(p.status)}</td>'
                    f'<td class="num">{p.attempts or ""}</td><td class="num">{_fmt(p.min_coherence)}</td>'
                    f'<td class="num">{_fmt(tension)}</td><td>{_e(p.reason)}</td></tr>')
    return f'<table id="points-{_e(block)}">' + "".join(rows) + "</table>"


def _banner(state: LiveState, *, final: bool, report: Path | None, report_pending: bool) -> str:
    kind = ("SIMULATED rig" if state.simulated is True else "real rig" if state.simulated is False
            else "MIXED rig (some roles simulated)")
    parts = [kind, f"archive {_e(state.archive)}"]
    parts.append(f"{state.points_done} of {state.points_total} points of this run done")
    if state.end is None:
        a = state.last_attempt
        if a is not None and state.current is not None:
            parts.append(f"last: {_e(a['block'])} point {a['point_number']} (x = {1e3 * a['x_m']:.1f} mm), attempt "
                         f"{a['attempt_number']} of {a['max_attempts']} {'passed' if a['passed'] else 'rejected'}")
        parts.append(f"ETA {_hms(state.eta_s)}")
        css = "banner"
    else:
        end = state.end
        text = f"scan {end['status']}"
        if end.get("message"):
            text += f" ({_e(end['message'])})"
        took = f" in {end['wall_s']:.1f} s" if math.isfinite(end.get("wall_s", math.nan)) else ""
        parts.insert(0, f"<strong>{text}</strong>: {end['measured']} points measured{took}")
        if end["status"] != "complete":
            parts.append(f"continue with <code>labstand run --resume {_e(state.archive)}</code>")
        css = "banner final" if end["status"] == "complete" else "banner stopped"
    if report is not None:
        parts.append(f'<a id="report-link" href="../report/index.html">the session report</a> ({_e(report)})')
    elif report_pending and state.end is not None:
        parts.append("the session report is being built")
    parts.append(f"updated {_e(state.updated_utc[:19].replace('T', ' '))} UTC"
                 + ("" if final else "; this page reloads itself"))
    return f'<p class="{css}" id="banner">' + " · ".join(parts) + "</p>"


def _last_attempt_figure(state: LiveState, figures: LiveFigures) -> str:
    a = state.last_attempt
    if a is None:
        return "<p>No attempt yet.</p>"
    if a.get("H1") is None:
        return f"<p>The last attempt ({_e(a['block'])} point {a['point_number']}) has no FRF: {_e(a['reason'])}</p>"
    f_Hz, block = a["f_Hz"], a["block"]
    verdict = "passed" if a["passed"] else f"rejected: {a['reason']}"
    where = f"{block} point {a['point_number']}, x = {1e3 * a['x_m']:.1f} mm"

    def draw() -> str:
        label, H_model = state.model_frf(block, a["x_m"], f_Hz, a.get("reference"))
        curves = [(a["H1"], a["coherence"], "#1f77b4", "", f"measured H1, attempt {a['attempt_number']}"),
                  (H_model, None, "#d62728", "50,30", label)]
        return frf_chart("last-frf-chart", f_Hz, curves, state.plot_top_Hz(f_Hz), phase=True,
                         title=f"{where}: H1 against the model")

    chart = figures.get("last", state.n_attempts, draw)
    return _figure("last-frf", chart, f"Last attempt: {where}, attempt {a['attempt_number']} of {a['max_attempts']}, "
                                      f"{verdict}; min coherence {_fmt(a['min_coherence'])} in the gate band.",
                   point=a["point_number"], block=block, attempt=a["attempt_number"])


def _block_figures(state: LiveState, block: str, figures: LiveFigures) -> str:
    usable = state.usable(block)
    if not usable or any(p.H1.shape != usable[0].H1.shape for p in usable):
        return ""
    f_Hz = usable[0].f_Hz
    top = state.plot_top_Hz(f_Hz)
    key = tuple((p.point_index, p.status) for p in usable)
    palette = svg.colors(len(usable))

    def overlay() -> str:
        curves = [(p.H1, p.coherence, color, "", f"point {p.point_number}: x = {1e3 * p.x_m:.1f} mm")
                  for p, color in zip(usable, palette)]
        return frf_chart(f"frf-all-{block}-chart", f_Hz, curves, top, phase=False, legend=len(curves) <= 10,
                         title=f"{block}: H1 of the {len(usable)} usable points so far")

    colours = "" if len(usable) <= 10 else (f" Colour from point {usable[0].point_number} (violet) to point "
                                            f"{usable[-1].point_number} (yellow); hover a curve for its point.")
    out = [_figure(f"frf-all-{block}", figures.get(f"all-{block}", key, overlay),
                   f"{block}: every point passed so far, overlaid (failed points left out).{colours}", block=block)]

    def modes() -> str | None:
        shapes = state.mode_shapes(block)
        if shapes is None:
            return None
        return mode_chart(f"modes-{block}-chart", shapes, f"{block}, T = {shapes.tension_N:.2f} N")

    out.append(_figure(f"modes-{block}", figures.get(f"modes-{block}", key, modes),
                       f"{block}: measured shapes (markers, quadrature component at the peaks of the points so far) "
                       f"against the FE shapes (lines), unit maximum at the measured points.", block=block))
    return "".join(out)


def point_chart(point: PointState, top_Hz: float) -> str:
    """One point's selected FRF, small: |H1| [dB] over coherence [1], decimated keeping the peaks."""
    color = STATUS_COLORS.get(point.status, "#1f77b4")
    return frf_chart(f"frf-{point.block}-point-{point.point_number}-chart", point.f_Hz,
                     [(point.H1, point.coherence, color, "", f"point {point.point_number}")], top_Hz, phase=False,
                     legend=False, width=320.0, bins=150,
                     title=f"point {point.point_number}, x = {1e3 * point.x_m:.1f} mm: {point.status}")


def _thumbnails(state: LiveState, block: str, figures: LiveFigures) -> str:
    out = []
    for p in state.block_points(block):
        if not p.finished or p.H1 is None:
            continue
        chart = figures.get(f"point-{block}-{p.point_index}", (p.status, p.attempts),
                            lambda p=p: point_chart(p, state.plot_top_Hz(p.f_Hz)))
        out.append(_figure(f"frf-{block}-point-{p.point_number}", chart,
                           f"{block} point {p.point_number} (x = {1e3 * p.x_m:.1f} mm): {p.status}"
                           + (f", {p.reason}" if p.reason else ""), point=p.point_number, block=block,
                           status=p.status))
    return '<div class="grid thumbs">' + "".join(out) + "</div>" if out else ""


def render_page(state: LiveState, figures: LiveFigures, *, final: bool = False, report: Path | None = None,
                report_pending: bool = False, reload_s: float = 2.0) -> str:
    """The live page of ``state`` as HTML text.

    Parameters
    ----------
    final : bool
        The run and its report are over: no self-reload.
    report : path, optional
        The session report, linked from the top of the page.
    report_pending : bool
        After the end of the scan, say that the report is being built.
    reload_s : float
        Reload interval of a page that is not final [s].
    """
    title = f"labstand live: {state.session_name or (state.archive.name if state.archive else '')}"
    status = state.end["status"] if state.end is not None else "measuring"
    head = [f"<title>{_e(title)}</title>", f"<style>{_CSS}</style>"]
    if not final:
        # location.reload keeps the scroll position; the meta refresh is for a browser without scripts
        head.append(f'<script id="live-reload">setTimeout(function () {{ location.reload(); }}, '
                    f"{int(1000 * reload_s)});</script>"
                    f'<noscript><meta http-equiv="refresh" content="{reload_s:g}"></noscript>')
    body = [f"<h1>{_e(title)}</h1>", _banner(state, final=final, report=report, report_pending=report_pending)]
    body.append("<h2>Last attempt</h2>" + _last_attempt_figure(state, figures))
    started = [b for b in state.blocks if any(p.status != "pending" for p in state.block_points(b))]
    for block in state.blocks:
        counts = state.status_counts(block)
        summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        body.append(f"<h2>{_e(block)} (nominal {state.tension_of(block):g} N): points</h2>"
                    f"<p>{_e(summary)}</p>")
        if block in started:
            body.append(_strip_map(state, block) + _points_table(state, block))
            body.append('<div class="grid">' + _block_figures(state, block, figures) + "</div>")
    series = state.tension_series()
    if series:
        chart = figures.get("tension", len(state.tension_readings), lambda: tension_chart("tension-chart", series))
        body.append("<h2>Tension</h2>" + _figure("tension", chart, "Load-cell readings before and after every "
                                                 "attempt, against time since the session started; dashed: nominal."))
    for block in started:
        thumbs = _thumbnails(state, block, figures)
        if thumbs:
            body.append(f"<h2>{_e(block)}: each point's FRF</h2>" + thumbs)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n{"".join(head)}\n</head>\n'
            f'<body data-status="{_e(status)}" data-points-done="{state.points_done}" '
            f'data-final="{"yes" if final else "no"}">\n' + "\n".join(body) + "\n</body>\n</html>\n")


def write_page(path: Path, text: str) -> Path:
    """Replace the page atomically: a reader sees the old page or the new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, text.encode("utf-8"))
    return path
