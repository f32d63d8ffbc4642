"""The closed-loop part of a session report: what the controller on the stand did, against its prediction.

Per block: the design's verdict (today's design against the chain-aware one); achieved against predicted
damping per mode (and today's prediction, with how far it is off); the ring-downs with the controller off
and on, their decay envelopes per mode and the control voltage at the bimorph; closed- against open-loop
FRFs at the sensor point; peak and RMS voltage of every test; the watchdog's stops.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from labstand.archive import SessionArchive
from labstand.archive.loopfile import LoopTestRecord
from labstand.errors import DataFormatError
from labstand.control.ringdown import envelope
from labstand.report import plots
from labstand.report.page import Page, Table
from labstand.report.render import Renderer
from labstand.scan.closed_loop import frf_of_runs, measured_damping_ratio

log = logging.getLogger(__name__)


def is_closed_loop(archive: SessionArchive) -> bool:
    """Whether the archive is a closed-loop session's (its session file had a [control] table)."""
    tables = archive.metadata.session_config.get("tables", {})
    return isinstance(tables, dict) and "control" in tables


def _pct(value: Any) -> str:
    return "—" if value is None else f"{100 * float(value):.2f} %"


def _rel(value: Any) -> str:
    return "—" if value is None else f"{100 * float(value):+.1f} %"


def _design_attrs(archive: SessionArchive, block: str) -> dict[str, Any] | None:
    stored = archive.controller(block)
    return None if stored is None else stored[1]


def _mode_frequency(design: dict[str, Any], mode: int) -> float | None:
    for m in design.get("chosen", {}).get("modes", []):
        if m["mode"] == mode:
            return float(m["open_frequency_Hz"])
    return None


def _pairs(records: list[LoopTestRecord]) -> list[tuple[str, LoopTestRecord | None, LoopTestRecord | None]]:
    """Ring-down tests grouped by excitation: (label, controller off, controller on)."""
    groups: dict[tuple[str, Any], dict[bool, LoopTestRecord]] = {}
    for r in records:
        t = r.test
        if t["kind"] == "ring_down":
            groups.setdefault((t["excitation"], t["mode"]), {})[bool(t["controller_on"])] = r
    out = []
    for (excitation, mode), by_state in groups.items():
        label = f"burst at mode {mode}" if excitation == "burst" else "the paper's w(0) = sin(3πx/L)/256"
        out.append((label, by_state.get(False), by_state.get(True)))
    return out


def _ring_down_figure(page: Page, block: str, label: str, off: LoopTestRecord | None, on: LoopTestRecord | None,
                      modes: list[int], design: dict[str, Any], renderer: Renderer, tag: str) -> None:
    """One figure per excitation: velocity off and on, decay envelopes per mode (log), bimorph voltage."""
    first = off or on
    fs = first.fs_Hz
    n = max(r.final_runs[0].velocity_V.size for r in (off, on) if r is not None)
    t = np.arange(n) / fs

    def padded(y: np.ndarray, fill: float = np.nan) -> np.ndarray:
        return np.concatenate([y, np.full(n - y.size, fill)])

    velocity, envelopes = [], []
    for name, rec in (("controller off", off), ("controller on", on)):
        if rec is None:
            continue
        v = rec.final_runs[0].velocity_V * rec.vibrometer_range_m_s_per_V
        velocity.append((name, padded(v)))
        start = int(rec.analysis.get("free_from_sample", 0))
        for k in modes:
            f = _mode_frequency(design, k)
            if f is not None and v.size - start > 64:
                env = np.full(v.size, np.nan)
                env[start:] = np.maximum(envelope(v[start:], fs, f), 1e-12)
                envelopes.append((f"mode {k}, {name}", padded(env)))
    panels = [(velocity, "velocity [m/s]", False)]
    if envelopes:
        panels.append((envelopes, "envelope [m/s]", True))
    if on is not None:
        panels.append(([("controller on", padded(on.final_runs[0].command_V * on.amplifier_gain, 0.0))],
                       "PZT voltage [V]", False))
    page.figure(f"{block}_ringdown_{tag}.svg",
                renderer.figure(plots.time_panels, t, panels, f"{block}: ring-down after the {label}"), f"Ring-down after the {label}, the controller off and on (it takes over when the excitation "
                      f"ends). Top: the vibrometer at the sensor point. Middle: decay envelopes per mode (Hilbert "
                      f"envelope of the velocity band-passed ±12 % around the mode; the slope is −ζω, so steeper "
                      f"is more damping). Bottom: the voltage at the bimorph (command × amplifier gain).")


def _frf_figure(page: Page, block: str, records: list[LoopTestRecord], renderer: Renderer) -> None:
    frfs = []
    for r in records:
        if r.test["kind"] == "frf" and any(run.stop is None for run in r.final_runs):
            est = frf_of_runs(r.final_runs, r.fs_Hz, r.vibrometer_range_m_s_per_V)
            frfs.append((f"controller {'on' if r.test['controller_on'] else 'off'}", est))
    if not frfs:
        return
    f = frfs[0][1].f_Hz
    H = np.vstack([e.H[0] for _, e in frfs])
    coh = np.vstack([e.coherence[0] for _, e in frfs])
    frf_figure = renderer.figure(plots.frf_overlay, f, H, coh, [n for n, _ in frfs],
                          f"{block}: FRF at the sensor, chirp to velocity", f_max_Hz=min(400.0, float(f[-1])))
    page.figure(f"{block}_closed_loop_frf.svg", frf_figure, "FRFs from the chirp added to the command to the velocity at the sensor point, with the "
                      "controller off and on (the anti-alias filter is in both; their ratio is the loop's "
                      "sensitivity function).")


def add_closed_loop_section(page: Page, archive: SessionArchive, renderer: Renderer) -> None:
    """Append the closed-loop section for every block with a controller."""
    page.heading("Closed loop: the controller on the stand")
    any_block = False
    for block in archive.blocks():
        try:
            attrs = _design_attrs(archive, block)
        except DataFormatError as exc:
            page.note(f"{block}: the stored controller cannot be used ({exc}); the block is left out.")
            continue
        if attrs is None:
            page.note(f"{block}: no controller was designed (the block was not reached).")
            continue
        any_block = True
        design = attrs["design"]
        records = archive.loop_tests(block)
        damaged = [d for d in archive.damaged_loop_tests() if d.block == block]
        if damaged:
            page.note(f"{block}: damaged test files, left out below: " + "; ".join(d.reason for d in damaged))
        page.heading(f"{block}: {design.get('chosen', {}).get('label', '')}", 3)
        page.paragraph(str(design.get("verdict", "")))
        chosen = design.get("chosen", {})
        page.definitions([("chain", str(design.get("chain", ""))), ("design", str(chosen.get("design", ""))),
                          ("loop rate", f"{attrs['fs_Hz']:g} Hz"), ("tension", f"{attrs['tension_N']:g} N"),
                          ("spectral radius (full model, chain)", f"{chosen['spectral_radius']:.6f}")])
        rows = []
        today = {m["mode"]: m["closed_damping_ratio"] for m in design.get("today", {}).get("modes", [])}
        controlled = design.get("controlled_modes") or []
        for m in design.get("chosen", {}).get("modes", []):
            k = m["mode"]
            if controlled and k not in controlled:
                continue
            measured, measured_off = measured_damping_ratio(records, k, True), measured_damping_ratio(records, k, False)
            err = None if measured is None else (m["closed_damping_ratio"] - measured) / measured
            t_err = None if measured is None or k not in today else (today[k] - measured) / measured
            rows.append((str(k), f"{m['open_frequency_Hz']:.1f}", _pct(m["open_damping_ratio"]), _pct(measured_off),
                         _pct(m["closed_damping_ratio"]), _pct(measured), _rel(err), _pct(today.get(k)), _rel(t_err)))
        page.table(Table(headers=("mode", "f [Hz]", "ζ open, model", "ζ open, measured", "ζ predicted (chain)",
                                  "ζ measured", "prediction error", "ζ today's design", "today's error"),
                         rows=tuple(rows)))
        modes = list(design.get("controlled_modes") or [m["mode"] for m in design.get("chosen", {}).get("modes", [])])
        for i, (label, off, on) in enumerate(_pairs(records)):
            shown = modes if "w(0)" in label else [int(label.split()[-1])]
            _ring_down_figure(page, block, label, off, on, shown, design, renderer, f"{i:02d}")
        _frf_figure(page, block, records, renderer)
        page.table(Table(headers=("test", "status", "peak PZT voltage [V]", "RMS PZT voltage [V]", "vibrometer range",
                                  "late clocks", "watchdog"), rows=tuple(
            (str(r.test["label"]), r.status, f"{r.analysis.get('peak_voltage_V', 0.0):.3g}",
             f"{r.analysis.get('rms_voltage_V', 0.0):.3g}", f"{r.vibrometer_range_m_s_per_V * 1e3:g} mm/s/V",
             str(sum(run.late_samples for run in r.runs)), "—" if r.stop is None else str(r.stop.get("reason")))
            for r in records)))
    if not any_block:
        page.note("No block of this closed-loop session has a controller yet.")
