"""``build_report``: the HTML session report of one archive (what a modal engineer looks at first).

Sections, in order: header (what, when, simulated or real, instruments, configuration, software,
seed, journal); per tension block the FRFs of all points (paper Figure 5), measurement against the
FE model at x = 8.4 cm and at a chosen point (Figure 6), measured against FE mode shapes with MAC
(Figures 7/8); the frequency table over the tension sweep (Table 2); tension readings over the
session; point status and quality; the LQR design when :mod:`labstand.control` offers one. A closed-loop
session's archive gets its own section instead of the scan's (:mod:`labstand.report.closed_loop_section`).
Parts whose inputs are absent get a visible note instead of a figure; nothing here raises on
missing data except an archive that cannot be opened at all.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import logging
import math
import os
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from labstand import progress
from labstand.archive import ArchiveError, FrfMatrix, SessionArchive
from labstand.archive.frames import gate_metric, gate_threshold
from labstand.archive.session import blocks_with_point_files, stack_frfs
from labstand.errors import DataFormatError
from labstand.model import StripModel
from labstand.model.paper import paper_frequencies
from labstand import modal_view
from labstand.report import optional, plots
from labstand.report.closed_loop_section import add_closed_loop_section, is_closed_loop
from labstand.report.control_section import add_control_section
from labstand.report.page import Fragment, Page, Table, fragment_of
from labstand.report.render import Renderer
from labstand.archive.tension import mean_tension_N

log = logging.getLogger(__name__)

#: Where the paper compares measurement and model (Figure 6) [m].
PAPER_POINT_X_M = 0.084
N_MODES = 3
REPORT_FILE = "index.html"


@dataclass(frozen=True)
class BlockModes:
    """The first modes of one block as the report identified them.

    Attributes
    ----------
    block : str
    tension_N : float
        Tension the FE model was evaluated at (mean load-cell reading, else nominal) [N].
    measured_f_Hz : ndarray, shape (n,)
    fe_f_Hz : ndarray, shape (N_MODES,)
    mac_diagonal : ndarray, shape (n,)
    method : str
    fitted_f_Hz : ndarray, shape (N_MODES,), or None
        Natural frequencies of the updated model (None without a fit) [Hz].
    """

    block: str
    tension_N: float
    measured_f_Hz: np.ndarray
    fe_f_Hz: np.ndarray
    mac_diagonal: np.ndarray
    method: str
    fitted_f_Hz: np.ndarray | None = None


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:.{digits}g}"
    return str(value)


def _header(page: Page, archive: SessionArchive) -> None:
    meta = archive.metadata
    events = archive.events()
    page.heading("Session")
    n_done = {b: len(archive.completed_points(b)) for b in archive.blocks()}
    if meta.simulated is True:
        mode, simulated = "SIMULATED rig (no hardware)", "yes"
    elif meta.simulated is False:
        mode, simulated = "real instruments", "no"
    else:  # a mixed rig: say which roles were simulated, the data are only partly measured
        roles = ", ".join(meta.simulated_roles) or "some roles"
        mode, simulated = f"MIXED rig: simulated {roles}, the other roles real", f"mixed ({roles})"
    page.paragraph(f"Scanning-vibrometer modal test of the tensioned Kapton strip driven by the PZT bimorph: "
                   f"{len(meta.plan.x_m)} planned points × {len(meta.plan.tensions_N)} tension block(s), "
                   f"{mode}.")
    software = meta.software.get("distributions", {}) if isinstance(meta.software, dict) else {}
    versions = ", ".join(f"{k} {v}" for k, v in sorted(software.items()) if v)
    page.definitions([
        ("archive", str(archive.directory)),
        ("started (UTC)", meta.created_utc.isoformat(timespec="seconds")),
        ("session status", archive.status),
        ("simulated", simulated),
        ("seed", _fmt(meta.seed)),
        ("planned points x [mm] (point 1, 2, …)", ", ".join(f"{1e3 * x:.1f}" for x in meta.plan.x_m)),
        ("tension blocks", ", ".join(f"{b} ({t:g} N): {n_done[b]}/{len(meta.plan.x_m)} points"
                                     for b, t in zip(meta.plan.block_names, meta.plan.tensions_N))),
        ("labstand", meta.labstand_version),
        ("python", str(meta.software.get("python", "—")).split()[0] if meta.software else "—"),
        ("software", versions or "—"),
        ("host", f"{meta.host.get('hostname', '—')} ({meta.host.get('platform', '—')})"),
        ("report written (UTC)", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")),
    ])
    page.heading("Instruments", 3)
    if meta.identities:
        page.table(Table(headers=("role", "identity"), rows=tuple(sorted((str(k), str(v))
                                                                        for k, v in meta.identities.items()))))
    else:
        page.note("The archive records no instrument identities.")
    page.heading("Configuration", 3)
    for title, config in (("session configuration", meta.session_config), ("rig configuration", meta.rig_config),
                          ("plan details", meta.plan.details)):
        page.preformatted(title, json.dumps(config, indent=2, sort_keys=True, default=str))
    notable = [e for e in events if e.get("kind") in ("interruption", "resume", "session_end", "note")]
    if notable:
        page.heading("Journal", 3)
        page.table(Table(headers=("time (UTC)", "event", "details"), rows=tuple(
            (str(e.get("time_utc", "")), str(e["kind"]),
             ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("kind", "time_utc"))) for e in notable)))


def _pick_point(matrix: FrfMatrix, x_m: float) -> int:
    return int(np.argmin(np.abs(matrix.x_m - x_m)))


def _band_max_Hz(matrix: FrfMatrix, fe_f_Hz: np.ndarray, f_max_Hz: float | None, details: dict) -> float:
    """Plot band: the caller's, else the quality gate's band (the paper shows 0–325 Hz) if it covers
    the FE third mode, else 1.3 × that mode; always within the frequency axis."""
    top = float(matrix.f_Hz[-1])
    if f_max_Hz is not None:
        return min(float(f_max_Hz), top)
    quality = details.get("quality") if isinstance(details, dict) else None
    band = quality.get("band_Hz") if isinstance(quality, dict) else None
    if isinstance(band, (list, tuple)) and len(band) == 2 and isinstance(band[1], (int, float)) \
            and band[1] > 1.05 * float(fe_f_Hz[-1]):
        return min(float(band[1]), top)
    return min(1.3 * float(fe_f_Hz[-1]), top)


@dataclass
class _Deferred:
    """What a block's section still needs once its fit is back: where it goes on the page, and the inputs."""

    slot: Future
    block: str
    matrix: FrfMatrix
    model: StripModel
    tension_N: float
    band_top_Hz: float
    reference: str
    modes: BlockModes | None
    fit: Future | None
    ident: Any
    picks: list


def _block_section(page: Page, archive: SessionArchive, block: str, renderer: Renderer, *,
                   point_x_m: float | None, estimator: str, n_elements: int, f_max_Hz: float | None,
                   fit: Future | None) -> _Deferred | None:
    meta = archive.metadata
    nominal = meta.plan.tension_of(block)
    page.heading(f"Block {block}: nominal tension {nominal:g} N")
    summaries = archive.point_summaries(block)
    if not summaries:
        page.note(f"Block {block} has no finished point yet: nothing to show.")
        return None
    pairs = archive.point_frfs(block)      # read once: the matrix and the references both come from it
    try:
        if not pairs:
            raise ArchiveError(f"{archive.directory}: block {block} has no point with an FRF (failed points excluded)")
        matrix = stack_frfs(pairs, estimator=estimator)
    except (ArchiveError, DataFormatError) as exc:
        page.note(f"No FRF figure for block {block}: {exc}")
        return None
    references = sorted({str(frf.reference) for _, frf in pairs})
    reference = references[0]
    if len(references) > 1:
        # one figure, one unit: the model curve can only be scaled to one of them
        page.note(f"The FRFs of {block} are per volt of different records ({', '.join(references)}): their "
                  f"levels are not comparable, and the model below is scaled for {reference}. Reprocess the "
                  f"points against one drive record.")
    tension_N = mean_tension_N(summaries, nominal)
    design = modal_view.design_for(tension_N, meta.session_config)
    model = StripModel(design, n_elements)
    fe = model.modes(N_MODES)
    band_top = _band_max_Hz(matrix, fe.frequencies_Hz, f_max_Hz, meta.plan.details)
    order = np.argsort(matrix.x_m, kind="stable")  # colours and legend run along the strip
    labels = [f"x = {1e3 * matrix.x_m[i]:.1f} mm" for i in order]
    page.figure(f"{block}_frf_all.svg", renderer.figure(
        plots.frf_overlay, matrix.f_Hz, matrix.H[order], matrix.coherence[order], labels,
        f"{block}: {estimator} velocity/drive of all {matrix.H.shape[0]} points, coherence below",
        f_max_Hz=band_top), f"FRFs of every usable point of {block} overlaid ({estimator}, referenced to {reference}); "
                            f"magnitude in dB re 1 (m/s)/V, phase in degrees, coherence (paper Figure 5).")
    slot: Future = Future()
    page.fragment(slot)        # the fit, the model comparison and the modal table: filled when the fit is back
    picks = [("paper", PAPER_POINT_X_M)] + ([("chosen", float(point_x_m))] if point_x_m is not None else [])
    modes, ident = _mode_section(page, block, matrix, model, fe.frequencies_Hz, tension_N, band_top, renderer)
    return _Deferred(slot=slot, block=block, matrix=matrix, model=model, tension_N=tension_N, band_top_Hz=band_top,
                     reference=reference, modes=modes, fit=fit, ident=ident, picks=picks)


def _finish_block(archive: SessionArchive, deferred: _Deferred, renderer: Renderer, n_elements: int) -> BlockModes | None:
    """The parts of a block's section that need its fit: fit table, measurement vs model, modal table."""
    page = Page(title="")
    d = deferred
    scale = modal_view.drive_scale(d.reference, archive.metadata.rig_config)
    # the nominal model's curves first: they need no fit, and the fit may still be running in a worker
    nominal = []
    for tag, wanted in d.picks:
        i = _pick_point(d.matrix, wanted)
        x = float(d.matrix.x_m[i])
        nominal.append((tag, wanted, i, x, scale.factor * _model_curve(
            d.model, x, d.matrix.f_Hz, d.band_top_Hz, drive=scale.drive, amplifier_gain=scale.amplifier_gain)))
    fitted = None
    if d.fit is not None:
        fit, why = d.fit.result()
        if fit is None:
            page.note(f"No updated model for {d.block}: {why}. The comparison below uses the nominal FE model.")
        else:
            fitted = _show_fit(page, d.block, fit, d.matrix.f_Hz, n_elements)
    for tag, wanted, i, x, H_model in nominal:
        curves = [(f"nominal FE model at T = {d.tension_N:.2f} N", H_model)]
        if fitted is not None:
            curves.append(("updated FE model (labstand.fit)", fitted[1](x, d.band_top_Hz)))
        where = "nearest point to the paper's 84 mm (Figure 6)" if tag == "paper" else \
            f"nearest point to the requested x = {1e3 * wanted:.1f} mm"
        page.figure(f"{d.block}_model_{tag}.svg", renderer.figure(
            plots.frf_vs_model, d.matrix.f_Hz, d.matrix.H[i], d.matrix.coherence[i], curves,
            f"{d.block}: measured vs FE model at x = {1e3 * x:.1f} mm", f_max_Hz=d.band_top_Hz),
            f"Measurement against the FE model at x = {1e3 * x:.1f} mm, {where}. {scale.explanation}.")
        if abs(x - wanted) > 0.005:
            page.note(f"No point within 5 mm of x = {1e3 * wanted:.1f} mm; shown: the nearest, {1e3 * x:.1f} mm.")
    result = d.modes
    if result is not None:
        if fitted is not None:
            result = dataclasses.replace(result, fitted_f_Hz=fitted[0])
        _modal_table(page, d.matrix, result, d.ident)
    d.slot.set_result(fragment_of(page))
    return result


def _modal_table(page: Page, matrix: FrfMatrix, modes: BlockModes, ident: Any) -> None:
    """Modal parameters of the block: f, zeta (or its bound when the lines cannot resolve it), complexity,
    model f and MAC."""
    df = float(np.median(np.diff(matrix.f_Hz)))
    rows = []
    for k in range(modes.measured_f_Hz.size):
        f = float(modes.measured_f_Hz[k])
        if ident is not None and k < ident.n_modes:
            zeta = float(ident.damping_ratios[k])
            damping = f"{100 * zeta:.3f}" if 2 * zeta * f >= df else f"< {100 * df / (2 * f):.3g} (not resolved)"
            complexity = f"{float(ident.complexity[k]):.3f}"
        else:
            damping, complexity = "—", "—"
        updated = "—" if modes.fitted_f_Hz is None else f"{float(modes.fitted_f_Hz[k]):.2f}"
        rows.append((str(k + 1), f"{f:.2f}", damping, complexity, f"{float(modes.fe_f_Hz[k]):.2f}", updated,
                     f"{float(modes.mac_diagonal[k]):.3f}"))
    page.heading(f"{modes.block}: modal parameters", 3)
    page.table(Table(headers=("mode", "f [Hz]", "ζ [%]", "complexity [1]", "nominal FE f [Hz]", "updated model f [Hz]",
                              "MAC [1]"), rows=tuple(rows)))


def _model_curve(model: StripModel, x_m: float, f_Hz: np.ndarray, f_max_Hz: float, **kwargs: Any) -> np.ndarray:
    """A model FRF for a figure: on the plotted lines only (NaN above), from the complex modes (a figure
    cannot tell it from the direct solve, at a hundredth of the cost)."""
    out = np.full(f_Hz.shape, np.nan + 0j)
    shown = (f_Hz <= f_max_Hz) & (f_Hz > 0)
    out[shown] = model.frf(np.array([x_m]), f_Hz[shown], method="modal", **kwargs)[0]
    return out


def _show_fit(page: Page, block: str, fit: Any, f_Hz: np.ndarray,
              n_elements: int) -> tuple[np.ndarray, Callable[[float, float], np.ndarray]]:
    """The fit's table; returns (updated natural frequencies [Hz], (x_m, f_max) -> updated FRF in the
    measurement's units)."""
    result = fit.result
    page.heading(f"{block}: FE model updated to the measurement (labstand.fit)", 3)
    def interval(p) -> str:
        lo, hi = getattr(p, "interval_95", (math.nan, math.nan))
        if not getattr(p, "identifiable", True):
            return "not identifiable: held at its start"
        return f"{lo:.5g} … {hi:.5g}" if math.isfinite(lo) else "–"

    page.table(Table(headers=("parameter", "initial", "fitted", "1σ (conditional)", "95 % interval", "unit",
                              "at bound"), rows=tuple(
        (p.name, f"{p.initial:.5g}", f"{p.value:.5g}", f"{p.std:.2g}", interval(p), p.unit or "1",
         "yes" if p.at_bound else "no")
        for p in result.parameters)))
    page.paragraph(f"Weighted FRF residual RMS {result.residual_rms_initial:.3g} → {result.residual_rms:.3g} over "
                   f"{result.n_lines} lines; polarity flipped: {'yes' if result.polarity_flipped else 'no'}; "
                   f"tension prior from {len(fit.tension_readings_N)} load-cell readings.")
    updated = StripModel(result.design, n_elements)
    sign = -1.0 if result.polarity_flipped else 1.0

    def frf_at(x_m: float, f_max_Hz: float) -> np.ndarray:
        return sign * fit.input_scale * _model_curve(updated, x_m, f_Hz, f_max_Hz, drive="pzt")

    return updated.modes(N_MODES).frequencies_Hz, frf_at


def _mode_section(page: Page, block: str, matrix: FrfMatrix, model: StripModel, fe_f_Hz: np.ndarray,
                  tension_N: float, band_top_Hz: float, renderer: Renderer) -> tuple[BlockModes | None, Any]:
    if matrix.H.shape[0] < 3:
        page.note(f"Mode shapes of {block} need at least 3 points with an FRF; {matrix.H.shape[0]} available.")
        return None, None
    peaks = modal_view.pick_resonances(matrix.f_Hz, matrix.H, N_MODES, f_max_Hz=band_top_Hz)
    if peaks.size == 0:
        page.note(f"No resonance peak found in the FRFs of {block} below {band_top_Hz:.0f} Hz: no mode shapes.")
        return None, None
    ident, why = optional.identify(matrix.f_Hz, matrix.H, x_m=matrix.x_m, coherence=matrix.coherence,
                                   near_Hz=peaks, band_Hz=(max(1.0, 0.5 * float(peaks[0])), band_top_Hz))
    if ident is not None:
        measured_f = np.asarray(ident.frequencies_Hz, dtype=float)
        shapes = np.asarray(ident.shapes, dtype=float)
        method = "labstand.fit LSCF poles + LSFD residues (real-rotated), one pole near each peak-picked resonance"
    else:
        page.note(f"{why}; the measured shapes below are peak-picked instead.")
        picked = modal_view.quadrature_shapes(matrix.f_Hz, matrix.H, matrix.x_m, peaks)
        measured_f, shapes, method = picked.f_Hz, picked.shapes, picked.method
    fe_at_points = model.mode_shapes(matrix.x_m, N_MODES)
    M = modal_view.mac_matrix(shapes, fe_at_points)
    aligned = modal_view.align_shapes(shapes, fe_at_points)
    x_dense = np.linspace(0.0, model.design.length_m, 400)
    fe_dense = model.mode_shapes(x_dense, N_MODES)
    # FE shapes scaled like the measured ones: unit max |.| at the measured points, sign of the data
    for k in range(N_MODES):
        peak = np.max(np.abs(fe_at_points[:, k]))
        if peak > 0:
            fe_dense[:, k] /= peak
    n = min(aligned.shape[1], N_MODES)
    diag = np.array([M[k, k] for k in range(n)])
    page.figure(f"{block}_modes.svg", renderer.figure(
        plots.mode_shapes, x_dense, fe_dense, matrix.x_m, aligned[:, :n], fe_f_Hz, measured_f[:n], diag,
        f"{block}: measured vs FE mode shapes (T = {tension_N:.2f} N), normalised [1]", length_m=float(x_dense[-1])),
        f"First {N_MODES} mode shapes along the strip: FE (lines) and measured (markers), unit maximum at the "
        f"measured points (paper Figures 7 and 8). Measured: {method}.")
    page.figure(f"{block}_mac.svg", renderer.figure(plots.mac_matrix, M, f"{block}: MAC measured vs FE [1]"),
                "Modal assurance criterion between measured and FE shapes at the measured points.")
    chart = getattr(ident, "chart", None) if ident is not None else None
    if chart is not None and chart.order.size:
        page.figure(f"{block}_stabilization.svg", renderer.figure(
            plots.stabilization, chart, identified_Hz=measured_f[:n],
            title=f"{block}: LSCF stabilization chart, model order [-] against frequency [Hz]"),
            "Stabilization chart of the LSCF identification: poles per model order (circles: stable in frequency, "
            "damping and participation; crosses: in frequency only; dots: new), over the normalised mode "
            "indicator; dotted lines: the identified modes.")
    return BlockModes(block=block, tension_N=tension_N, measured_f_Hz=measured_f[:n],
                      fe_f_Hz=np.asarray(fe_f_Hz, dtype=float), mac_diagonal=diag, method=method), ident


#: Tensions and elements of the model curves of the tension-sweep figure (smooth in T; 64 elements are
#: within 1e-4 of converged, far below what a figure shows).
SWEEP_TENSIONS = 6
SWEEP_ELEMENTS = 64


def sweep_figure(measured: Sequence[tuple[float, int, float]], t_lo_N: float, t_hi_N: float,
                 session_config: dict, paper: Sequence[tuple[float, int, float]]):
    """The tension-sweep figure with its FE curves computed here (a worker job)."""
    grid = np.linspace(t_lo_N, t_hi_N, SWEEP_TENSIONS)
    curve = np.vstack([StripModel(modal_view.design_for(t, session_config), SWEEP_ELEMENTS)
                       .modes(N_MODES).frequencies_Hz for t in grid])
    return plots.frequency_vs_tension(measured, grid, curve, paper, "Natural frequencies [Hz] against tension [N]")


def _submit_sweep_figure(results: Sequence[BlockModes], session_config: dict, renderer: Renderer) -> Future | None:
    """The tension-sweep figure: measured frequencies and tensions need no fit, so it is drawn while the fits run."""
    if not results:
        return None
    paper = paper_frequencies()
    measured = [(r.tension_N, k + 1, float(f)) for r in results for k, f in enumerate(r.measured_f_Hz)]
    tensions = [r.tension_N for r in results] + [p.tension_N for p in paper]
    return renderer.figure(sweep_figure, measured, min(tensions) - 0.5, max(tensions) + 0.5, session_config,
                           [(p.tension_N, p.mode, p.experiment_Hz) for p in paper])


def _sweep_section(page: Page, results: Sequence[BlockModes], figure: Future | None) -> None:
    page.heading("Natural frequencies over the tension sweep (Table 2)")
    if not results or figure is None:
        page.note("No block gave natural frequencies, so there is no tension-sweep table.")
        return
    paper = paper_frequencies()
    rows = []
    for r in results:
        for k in range(r.measured_f_Hz.size):
            fe = float(r.fe_f_Hz[k])
            f = float(r.measured_f_Hz[k])
            ref = [p for p in paper if p.mode == k + 1 and abs(p.tension_N - r.tension_N) <= 0.2]
            fitted = "—" if r.fitted_f_Hz is None else f"{float(r.fitted_f_Hz[k]):.1f}"
            rows.append((r.block, f"{r.tension_N:.2f}", str(k + 1), f"{f:.1f}", f"{fe:.1f}",
                         f"{100 * (f - fe) / f:+.1f}", fitted, f"{r.mac_diagonal[k]:.3f}",
                         f"{ref[0].experiment_Hz:g}" if ref else "—",
                         f"{ref[0].paper_model_Hz:g}" if ref and ref[0].paper_model_Hz else "—"))
    page.table(Table(headers=("block", "tension [N]", "mode", "measured [Hz]", "FE [Hz]",
                              "(meas − FE)/meas [%]", "updated model [Hz]", "MAC", "paper experiment [Hz]", "paper model [Hz]"),
                     rows=tuple(rows)))
    page.paragraph("Tension is the mean load-cell reading of the block; the paper's columns are filled where it "
                   "reports a tension within 0.2 N. Error sign as in the paper (negative = model high).")
    page.figure("tension_sweep.svg", figure,
                "First three natural frequencies against tension: this session, the paper's Table 2 experiment and "
                "this FE model.")


def _parse_time(text: Any) -> _dt.datetime | None:
    try:
        return _dt.datetime.fromisoformat(str(text))
    except ValueError:
        return None


def _tension_section(page: Page, archive: SessionArchive, renderer: Renderer) -> None:
    page.heading("Tension readings over the session")
    start = archive.metadata.created_utc
    series = []
    for block in archive.blocks():
        t_min, values = [], []
        for s in archive.point_summaries(block):
            for time_key, value_key in (("started_utc", "tension_before_N"), ("finished_utc", "tension_after_N")):
                when, value = _parse_time(s.get(time_key)), s.get(value_key)
                if when is not None and isinstance(value, (int, float)) and math.isfinite(float(value)):
                    t_min.append((when - start).total_seconds() / 60.0)
                    values.append(float(value))
        if values:
            series.append((block, np.array(t_min), np.array(values), archive.plan.tension_of(block)))
    if not series:
        page.note("No load-cell reading is recorded in this archive.")
        return
    page.figure("tension_history.svg", renderer.figure(plots.tension_history, series,
                                                       "Load-cell tension [N] during the session"),
                "Tension read before the first and after the last attempt of every point, against time "
                      "since the session started; dashed: block nominal.")
    rows = tuple((b, f"{nom:g}", f"{v.mean():.3f}", f"{v.min():.3f}", f"{v.max():.3f}", f"{v.std():.3f}")
                 for b, _, v, nom in series)
    page.table(Table(headers=("block", "nominal [N]", "mean [N]", "min [N]", "max [N]", "std [N]"), rows=rows))


def _status_section(page: Page, archive: SessionArchive, renderer: Renderer) -> None:
    page.heading("Point status and quality")
    threshold, quantile = gate_threshold(archive)
    band = (archive.plan.details.get("quality") or {}).get("band_Hz") if isinstance(
        archive.plan.details.get("quality"), dict) else None
    band_text = f" in {band[0]:g}-{band[1]:g} Hz" if band else ""
    metric = (f"{quantile:g}-quantile of the coherence{band_text}" if quantile else
              f"minimum coherence{band_text}")
    gate_text = metric + (f" (gate: ≥ {threshold:g})" if threshold is not None else "")
    any_point = False
    for block in archive.blocks():
        summaries = archive.point_summaries(block)
        missing = sorted(set(range(len(archive.plan.x_m))) - {int(s["point_index"]) for s in summaries})
        if not summaries:
            page.note(f"{block}: no finished point.")
            continue
        any_point = True
        counts = {st: sum(s.get("status") == st for s in summaries) for st in ("ok", "retried", "failed")}
        page.heading(f"{block}: {counts['ok']} ok, {counts['retried']} retried, {counts['failed']} failed"
                     + (f", {len(missing)} not measured" if missing else ""), 3)
        rows, classes = [], []
        for s in summaries:
            status = str(s.get("status"))
            rows.append((str(int(s["point_index"]) + 1), f"{1e3 * float(s.get('x_m', math.nan)):.1f}", status,
                         _fmt(s.get("retries")), _fmt(gate_metric(s), 3), _fmt(s.get("tension_before_N")),
                         _fmt(s.get("tension_after_N")), str(s.get("reason") or "")))
            classes.append(("", "", f"status-{status}", "", "", "", "", ""))
        page.table(Table(headers=("point", "x [mm]", "status", "retries", f"gate coherence [1]",
                                  "T before [N]", "T after [N]", "reason"),
                         rows=tuple(rows), cell_classes=tuple(classes)))
        page.paragraph(f"Gate coherence: the {gate_text}, the number the quality gate held to its threshold. "
                       "Every gate metric of every point is in the archive (quality_json) and in "
                       "SessionArchive.to_dataframe().")
        if missing:
            page.note(f"{block}: planned points without a file (not measured): {[i + 1 for i in missing]}.")
        page.figure(f"{block}_quality.svg", renderer.figure(
            plots.point_quality, np.array([float(s["x_m"]) for s in summaries]),
            np.array([gate_metric(s) for s in summaries]), [str(s.get("status")) for s in summaries],
            np.array([int(s.get("retries", 0)) for s in summaries]),
            f"{block}: quality gate metric [1] and retries [-] per point", threshold=threshold,
            metric_label=f"{'%g-quantile' % quantile if quantile else 'min'} coherence [1]"),
            f"The quality gate's metric per point of {block} ({gate_text}), coloured by status; dashed: the gate's "
            "threshold.")
    damaged = archive.damaged_points()
    if damaged:
        page.note("Damaged point files, left out of every figure and table above: " + "; ".join(
            f"{d.block} point {d.point_index + 1} ({d.path.name}): {d.reason}" for d in damaged))
    if not any_point:
        page.note("No point has been measured in this session.")


def build_report(archive_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None, *,
                 point_x_m: float | None = None, estimator: str = "H1", n_elements: int = 128,
                 f_max_Hz: float | None = None, fit_model: bool = True, workers: int | None = None) -> Path:
    """Write the HTML report of a session archive: one self-contained page, figures embedded.

    Parameters
    ----------
    archive_dir : path
        A ``labstand-archive/1`` session directory (may be unfinished or still being written).
    out_dir : path, optional
        Directory for ``index.html`` (created); default ``<archive_dir>/report``.
    point_x_m : float, optional
        A second point to compare with the model, besides x = 8.4 cm [m].
    estimator : {'H1', 'H2'}
    n_elements : int
        FE elements for the model curves (128 is converged to plotting accuracy).
    f_max_Hz : float, optional
        Upper end of the plotted band [Hz]; default the quality gate's band, or 1.3 × the FE third
        natural frequency.
    fit_model : bool
        Update the FE model to each block with :mod:`labstand.fit` (a few seconds per block) and
        show it beside the nominal model.
    workers : int, optional
        Worker processes for the fits, the LQR section and the figures (default 2, or
        ``$LABSTAND_REPORT_WORKERS``; 0 = everything in this process).

    Returns
    -------
    Path
        The written ``index.html``.

    Raises
    ------
    DataFormatError
        If ``archive_dir`` is not a readable archive.
    """
    with Renderer(workers) as renderer:
        # the fits are the longest jobs: they start before this process even opens the archive, so that a
        # worker's imports and fit run beside the reading here (a fit checks the archive itself)
        early_fits = {b: renderer.submit(optional.fit_block, Path(archive_dir), b)
                      for b in blocks_with_point_files(archive_dir)} if fit_model else {}
        archive = SessionArchive.open(archive_dir)
        return _write_report(archive, early_fits, renderer, out_dir=out_dir, point_x_m=point_x_m,
                             estimator=estimator, n_elements=n_elements, f_max_Hz=f_max_Hz)


def _write_report(archive: SessionArchive, early_fits: dict[str, Future], renderer: Renderer, *,
                  out_dir: str | os.PathLike[str] | None, point_x_m: float | None, estimator: str, n_elements: int,
                  f_max_Hz: float | None) -> Path:
    out = Path(out_dir) if out_dir is not None else archive.directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    page = Page(title=f"labstand session report: {archive.directory.resolve().name}")
    blocks = list(archive.blocks())
    closed_loop = is_closed_loop(archive)
    # one step per block section, one per block's fit and model comparison, one for the figures
    steps = 1 if closed_loop else 2 * len(blocks) + 1
    with progress.bar(total=steps, desc="report", unit="part") as meter:
        if closed_loop:
            # a closed-loop session measures no scan points: its own section instead of the scan's
            meter.set_postfix_str("closed loop")
            _header(page, archive)
            add_closed_loop_section(page, archive, renderer)
            path = page.write(out / REPORT_FILE)
            meter.update()
            return path
        fits = {b: early_fits.get(b) if archive.point_summaries(b) else None for b in blocks}
        # the other slow job next, so that the workers run it while this process draws up the rest
        control = renderer.submit(control_fragment, archive.directory, n_elements)
        _header(page, archive)
        deferred = []
        for block in blocks:
            meter.set_postfix_str(block)
            d = _block_section(page, archive, block, renderer, point_x_m=point_x_m, estimator=estimator,
                               n_elements=n_elements, f_max_Hz=f_max_Hz, fit=fits[block])
            if d is not None:
                deferred.append(d)
            meter.update()
        sweep_slot: Future = Future()
        page.fragment(sweep_slot)
        _tension_section(page, archive, renderer)
        _status_section(page, archive, renderer)
        page.fragment(control)
        sweep_figure_job = _submit_sweep_figure([d.modes for d in deferred if d.modes is not None],
                                                archive.metadata.session_config, renderer)
        results = []
        for d in deferred:
            meter.set_postfix_str(f"{d.block}: fit and model" if d.fit is not None else f"{d.block}: model")
            result = _finish_block(archive, d, renderer, n_elements)
            if result is not None:
                results.append(result)
            meter.update()
        meter.update(len(blocks) - len(deferred))  # blocks without points have nothing to finish
        sweep = Page(title="")
        _sweep_section(sweep, results, sweep_figure_job)
        sweep_slot.set_result(fragment_of(sweep))
        meter.set_postfix_str("figures")
        path = page.write(out / REPORT_FILE)
        meter.update()
        return path


def control_fragment(archive_dir: Path, n_elements: int) -> Fragment:
    """The LQR section, built on its own (a worker job): its parts with the figures inside."""
    page = Page(title="")
    add_control_section(page, SessionArchive.open(archive_dir), Renderer(0), n_elements=n_elements)
    return fragment_of(page)
