"""Report pages for data that is not a labstand archive.

- :func:`build_source_report`: any FRF source (UFF/CSV/npz FRFs, time data, an archive read as FRF
  sets): what was read and how, FRF magnitude/phase with coherence when present, the stabilization
  chart, the modal-parameter table, AutoMAC, and the mode shapes when the positions are known;
- :func:`build_frf_report`: one :class:`FRFEstimate` (reprocessed time data) with its peaks.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from labstand.report import plots
from labstand.report.page import Page, Table
from labstand.report.render import Renderer
from labstand.signals.frf import FRFEstimate
from labstand.signals.reprocess import find_frf_peaks

log = logging.getLogger(__name__)


def build_frf_report(estimate: FRFEstimate, out_dir: str | os.PathLike[str], title: str, *,
                     sources: Sequence[str | os.PathLike[str]] = (), f_max_Hz: float | None = None,
                     prominence_dB: float = 10.0) -> Path:
    """Write an HTML page (``index.html``, figures inline) for an FRF estimate.

    Parameters
    ----------
    estimate : FRFEstimate
        E.g. from :func:`labstand.signals.reprocess_time_data`; every response channel is shown.
    out_dir : path
        Directory for the page and figures (created).
    title : str
        Page title (say what the data is).
    sources : paths, optional
        The files the records came from, listed in the header.
    f_max_Hz : float, optional
        Upper end of the plotted band and of the peak search [Hz]; default the whole axis.
    prominence_dB : float
        Minimum prominence of a listed peak [dB].

    Returns
    -------
    Path
        The written ``index.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page = Page(title=title)
    f = np.asarray(estimate.f_Hz)
    top = float(f[-1]) if f_max_Hz is None else min(float(f_max_Hz), float(f[-1]))
    drive_unit = estimate.drive_unit or "drive unit"
    units = estimate.response_units or ("response unit",) * estimate.n_channels
    names = estimate.channel_names or tuple(f"channel {i}" for i in range(estimate.n_channels))
    page.heading("Data and processing")
    page.definitions([
        ("sources", ", ".join(str(s) for s in sources) or "not given"),
        ("channels", ", ".join(f"{n} [{u}]" for n, u in zip(names, units))),
        ("drive unit", drive_unit),
        ("sample rate", f"{estimate.fs_Hz:g} Hz"),
        ("records / averages", f"{estimate.n_records} / {estimate.n_averages}"),
        ("FFT length, segment, overlap", f"{estimate.n_fft}, {estimate.nperseg}, {estimate.noverlap} samples"),
        ("resolution", f"{estimate.df_Hz:g} Hz"),
        ("window", estimate.window.text),
        ("detrend", estimate.detrend),
        ("estimator shown", estimate.estimator),
        ("window-added decay rate", f"{estimate.added_decay_rate_1_per_s:g} 1/s"),
        ("report written (UTC)", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")),
    ])
    unit_label = units[0] if len(set(units)) == 1 else "response unit"
    page.figure("frf.svg", plots.frf_overlay(
        f, np.asarray(estimate.H), np.asarray(estimate.coherence), list(names),
        f"{estimate.estimator} of {estimate.n_channels} channel(s) [({unit_label})/{drive_unit}] with coherence",
        response_unit=unit_label, drive_unit=drive_unit, f_max_Hz=top), f"{estimate.estimator} magnitude (dB re 1 ({unit_label})/{drive_unit}), phase (deg) and "
                      f"ordinary coherence of every channel.")
    page.heading("Resonance peaks")
    for i, channel in enumerate(names):
        peaks = find_frf_peaks(f, np.asarray(estimate.H)[i], prominence_dB=prominence_dB, f_max_Hz=top,
                               coherence=np.asarray(estimate.coherence)[i])
        if not peaks:
            page.note(f"{channel}: no peak with prominence >= {prominence_dB:g} dB below {top:g} Hz.")
            continue
        page.table(Table(headers=("channel", "f [Hz]", f"|H| [({units[i]})/{drive_unit}]", "prominence [dB]",
                                  "coherence [1]"),
                         rows=tuple((channel, f"{p.f_Hz:.2f}", f"{p.magnitude:.4g}", f"{p.prominence_dB:.1f}",
                                     "—" if p.coherence is None else f"{p.coherence:.4f}") for p in peaks)))
    return page.write(out / "index.html")


def build_source_report(source: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                        band_Hz: tuple[float, float] | None = None, order: int | None = None,
                        geometry: str | os.PathLike[str] | None = None, time: Any = None,
                        x_m: Sequence[float] | None = None, workers: int | None = None) -> Path:
    """Write ``out_dir/index.html`` for any FRF source (see the module docstring); returns its path."""
    from labstand.fit.identify import identify_source
    from labstand.fit.mac import mac_matrix

    result = identify_source(source, band_Hz=band_Hz, order=order, geometry=geometry, time=time, x_m=x_m)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page = Page(title=f"labstand report: {Path(source).name}")
    with Renderer(workers) as renderer:
        page.heading("Data")
        page.definitions([("source", str(result.source.path)), ("kind", result.source.kind),
                          *[(f"note {k + 1}", note) for k, note in enumerate(result.source.notes)],
                          ("report written (UTC)", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))])
        for k, ident in enumerate(result.sets):
            s = ident.frf_set
            tag = f"set{k + 1}"
            page.heading(f"{s.name}: {s.n_responses} response(s) x {s.n_references} reference(s)")
            page.definitions([("FRF", f"{s.quantity} [{s.unit_text}]"), ("estimator", s.estimator or "not stated"),
                              ("lines", f"{s.n_f}, {s.f_Hz[0]:g} .. {s.f_Hz[-1]:g} Hz, {s.df_Hz:.4g} Hz apart"),
                              ("responses", ", ".join(s.response_labels()[:40]) + (" …" if s.n_responses > 40 else "")),
                              ("positions [mm]", "unknown" if s.x_m is None else
                               ", ".join(f"{1e3 * x:.1f}" for x in s.x_m[:40]))])
            H, coh = s.matrix(ident.reference)
            shown = slice(0, min(s.n_responses, 30))
            page.figure(f"{tag}_frf.svg", renderer.figure(
                plots.frf_overlay, s.f_Hz, H[shown], None if coh is None else coh[shown], s.response_labels()[shown],
                f"{s.name}: {s.estimator or 'FRF'} magnitude, phase" + (", coherence" if coh is not None else ""),
                response_unit=s.response_unit or "response unit", drive_unit=s.reference_unit or "reference unit"),
                "FRFs of the set" + ("" if s.n_responses <= 30 else " (the first 30)") + ".")
            chart = ident.identification.chart
            if chart is not None and chart.order.size:
                page.figure(f"{tag}_stabilization.svg", renderer.figure(
                    plots.stabilization, chart, identified_Hz=[m.frequency_Hz for m in ident.modes],
                    title=f"{s.name}: LSCF stabilization chart, model order [-] against frequency [Hz]"),
                    f"LSCF poles per model order 2..{ident.order} in {ident.band_Hz[0]:g}-{ident.band_Hz[1]:g} Hz; "
                    "dotted: the modes listed below.")
            page.heading(f"{s.name}: modal parameters (LSCF + LSFD)", 3)
            page.table(Table(headers=("mode", "f [Hz]", "ζ [%]", "complexity [1]"), rows=tuple(
                (str(i + 1), f"{m.frequency_Hz:.3f}", m.damping_text(), f"{m.complexity:.3f}")
                for i, m in enumerate(ident.modes))))
            if any(not m.damping_resolved for m in ident.modes):
                page.note(f"Damping not resolved: the half-power bandwidth 2ζf of these modes is narrower than the "
                          f"{s.df_Hz:.4g} Hz line spacing, so the data only bound ζ below df/2f.")
            shapes = np.array([m.shape for m in ident.modes]).T if ident.modes and ident.modes[0].shape else None
            if shapes is not None and shapes.shape[1] >= 2:
                finite = np.all(np.isfinite(shapes), axis=1)
                page.figure(f"{tag}_automac.svg", renderer.figure(
                    plots.mac_matrix, mac_matrix(shapes[finite], shapes[finite]), f"{s.name}: AutoMAC [1]",
                    col_label="mode"), "AutoMAC of the identified mode shapes: off-diagonal values near 0 mean "
                                       "distinct, well-observed modes.")
            if shapes is not None and s.x_m is not None and np.sum(np.isfinite(s.x_m)) >= 3:
                page.figure(f"{tag}_shapes.svg", renderer.figure(
                    plots.measured_shapes, s.x_m, shapes, [m.frequency_Hz for m in ident.modes],
                    f"{s.name}: identified mode shapes [1]"),
                    "Real mode shapes (LSFD residues rotated to real, max |.| = 1) against the response positions.")
        return page.write(out / "index.html")
