"""The LQR part of the report (paper Figures 9 and 10), drawn when :mod:`labstand.control` is there.

The controller is designed on the FE model of the first measured block's tension (the strip the
session measured), and the full-order model's response to the paper's initial disturbance is shown
open- and closed-loop, with the control voltage. A sensor ranking is shown when the control
package offers one (``rank_sensors``).
"""

from __future__ import annotations

import importlib
import logging
from types import ModuleType
from typing import Any

import numpy as np

from labstand.archive import SessionArchive
from labstand.errors import LabstandError
from labstand.model import StripModel
from labstand import modal_view
from labstand.report import plots
from labstand.report.page import Page, Table
from labstand.report.render import Renderer
from labstand.archive.tension import mean_tension_N

log = logging.getLogger(__name__)

#: Record simulated for the figures: long enough for the closed loop to settle (paper: 0.15 s) [s].
RECORD_S = 1.0
FS_HZ = 4000.0
#: Control is designed on a coarser mesh: the full-order plant has 2 n_dof states.
CONTROL_ELEMENTS = 64
#: How a design or simulation fails on a given model (DesignError is a LabstandError); a TypeError or
#: AttributeError is a bug in this module or labstand.control and must not be turned into a note.
_CONTROL_ERRORS = (LabstandError, ValueError, ArithmeticError, np.linalg.LinAlgError)


def _import(name: str) -> tuple[ModuleType | None, str]:
    try:
        return importlib.import_module(name), ""
    except ImportError as exc:
        return None, f"{name} is not importable ({exc})"


def _session_tension_N(archive: SessionArchive) -> float:
    """Mean load-cell reading of the first block that has one, else the first nominal tension [N]."""
    for block in archive.blocks():
        summaries = archive.point_summaries(block)
        if summaries:
            return mean_tension_N(summaries, archive.plan.tension_of(block))
    return float(archive.plan.tensions_N[0])


def add_control_section(page: Page, archive: SessionArchive, renderer: Renderer, *, n_elements: int) -> None:
    """Append the LQR section (or a note saying why there is none)."""
    page.heading("LQR control (FE model of the measured strip)")
    lqr, why_lqr = _import("labstand.control.lqr")
    sim, why_sim = _import("labstand.control.simulate")
    if lqr is None or sim is None:
        page.note(f"No LQR figures: {why_lqr or why_sim}.")
        return
    tension_N = _session_tension_N(archive)
    model = StripModel(modal_view.design_for(tension_N, archive.metadata.session_config),
                       min(n_elements, CONTROL_ELEMENTS))
    try:
        design = lqr.design_lqr(model)
        open_loop = sim.simulate_disturbance(model, None, t_end_s=RECORD_S, fs_Hz=FS_HZ)
        closed_loop = sim.simulate_disturbance(model, design, t_end_s=RECORD_S, fs_Hz=FS_HZ)
    except _CONTROL_ERRORS as exc:
        log.warning("LQR section skipped: %s", exc)
        page.note(f"No LQR figures: the control package failed ({type(exc).__name__}: {exc}).")
        return
    w = design.weights
    kappa = model.design.patch.moment_per_volt_Nm_per_V
    page.paragraph(f"LQR designed by labstand.control on the {design.n_modes}-mode model at T = {tension_N:.2f} N "
                   f"({model.n_elements} elements), weights q1 = {w.q1:g}, q2 = {w.q2:g}, r = {w.r:g} (the "
                   f"paper's [100 1 0.01] by default), actuator κ = {kappa:.3g} N·m/V; response of the full-order "
                   f"model to the paper's initial displacement sin(3πx/L)/256, zero velocity.")
    length = model.design.length_m
    picks = [length / 6.0, length / 2.0]
    cols = [int(np.argmin(np.abs(open_loop.x_m - x))) for x in picks]
    peak_mm = 1e3 * max(np.abs(open_loop.displacement_m).max(), 1e-30)
    for sim_result, tag, fig_no in ((open_loop, "uncontrolled", 9), (closed_loop, "controlled", 10)):
        curves = [(f"x = {1e3 * sim_result.x_m[c]:.1f} mm", 1e3 * sim_result.displacement_m[c]) for c in cols]
        curves.append(("max over x of |w|", 1e3 * sim_result.envelope_m))
        page.figure(f"lqr_{tag}.svg", renderer.figure(
            plots.time_series, sim_result.t_s, curves, f"{tag.capitalize()} response w(x, t) [mm]",
            "displacement w [mm]", ylim=(-1.1 * peak_mm, 1.1 * peak_mm)),
            f"{tag.capitalize()} response of the strip (paper Figure {fig_no}).")
    page.figure("lqr_voltage.svg", renderer.figure(plots.time_series, closed_loop.t_s, [("u(t)", closed_loop.voltage_V)],
                                                   "Control voltage at the PZT [V]", "PZT voltage [V]"),
                "PZT voltage the LQR controller commands.")

    def _settle(value: Any) -> str:
        return f"not within the {RECORD_S:g} s record" if value is None else f"{1e3 * float(value):.1f} ms"

    page.table(Table(headers=("quantity", "uncontrolled", "controlled"), rows=(
        ("peak |w| [mm]", f"{1e3 * np.abs(open_loop.displacement_m).max():.3f}",
         f"{1e3 * np.abs(closed_loop.displacement_m).max():.3f}"),
        ("envelope settling (2 %)", _settle(open_loop.settling_time_envelope_s()),
         _settle(closed_loop.settling_time_envelope_s())),
        ("energy settling (1 %)", _settle(open_loop.settling_time_energy_s()),
         _settle(closed_loop.settling_time_energy_s())),
        ("peak PZT voltage [V]", "0", f"{closed_loop.peak_voltage_V:.3g}"),
    )))
    settled = closed_loop.settling_time_energy_s()
    page.note(f"The paper reports the strip damped out after {sim.PAPER_SETTLING_TIME_S:g} s with a "
              f"{sim.PAPER_PEAK_VOLTAGE_V:g} V peak. This design on this model: energy settling (1 %) "
              f"{_settle(settled)} controlled, {_settle(open_loop.settling_time_energy_s())} uncontrolled, peak "
              f"{closed_loop.peak_voltage_V:.3g} V, with κ = {kappa:.3g} N·m/V. See `labstand lqr` for the "
              f"sweeps over κ and r.")
    _sensor_ranking(page, model, np.asarray(archive.plan.x_m, dtype=float), renderer)


def _sensor_ranking(page: Page, model: StripModel, candidates_m: np.ndarray, renderer: Renderer) -> None:
    control, why = _import("labstand.control")
    if control is None:
        page.note(f"No sensor ranking: {why}.")
        return
    try:
        rows = [(r.x_m, r.score) for r in control.rank_sensors(model, candidates_m)]
    except _CONTROL_ERRORS as exc:
        page.note(f"No sensor ranking: rank_sensors() failed ({type(exc).__name__}: {exc}).")
        return
    if not rows:
        page.note("The session plans no scan point to rank.")
        return
    page.figure("lqr_sensors.svg", renderer.figure(
        plots.bars, [f"{1e3 * x:.1f}" for x, _ in rows], np.array([s for _, s in rows]),
        "Sensor ranking: observability score [m² s⁻¹ J⁻¹] per scan point", "score [m² s⁻¹ J⁻¹]",
        xlabel="sensor x [mm], best first"), "The session's scan points ranked as velocity-sensor positions by labstand.control "
                      "(2 × smallest eigenvalue of the energy-coordinate observability Gramian of the first modes; "
                      "higher is better).")
