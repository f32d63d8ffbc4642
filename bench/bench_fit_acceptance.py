"""Model updating on simulated lab days with a hidden truth: errors and interval coverage, case by case.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_fit_acceptance.py [--fidelity default|high|both]``.

Each case of ``tests/fit_cases.py`` (creep, a grip slip for good or for a while, scripted faults, a
timeout and its resume, random dropouts; several seeds, tensions, patch edges, damping and actuator
factors) is measured by ``labstand run`` on the simulated rig and fitted by ``labstand.fit.fit_archive``
with its defaults (tension, patch position, one Kelvin-Voigt factor, actuator; each point at its own
tension; Huber loss; 200 bootstrap replicates). The truth is the simulated world's own: the tension of
the model each burst was simulated with, averaged over the fitted points, and the world's strip.
A second fit frees the patch and strip Kelvin-Voigt coefficients and the patch stiffness separately
and reports which of them the data can identify.

``--fidelity default`` runs the rig file as it is; ``high`` sets ``[daq.world] oversample = 16`` and
``n_modes = 127`` (every mode of the 128-element world). The default simulation has two errors of its
own: its velocity carries the first-order hold's sinc^2(f / (oversample fs)) while its monitor does not
(-0.26 % at 220 Hz, -0.44 % at 287 Hz with oversample 4: the analog filter's first-order-hold
discretisation is exact for the piecewise-linear drive, not for the smooth velocity), and its 30-mode
time response leaves out the damping coupling to the higher modes (+1.7 mrad of phase). Both lie below
the noise of a line but are the same at every line and point. A real chain has errors of the same form
(two channels' filters never match: a log-gain ~ f^2 and a delay), so the fit models them
(``chain_response``, on by default); ``high`` removes the simulator's, so that what the table measures
is the fit. ``--no-chain`` fits without the chain's terms, as before.

Acceptance (issue 15): tension within 0.1 %, patch position within 0.1 mm, Kelvin-Voigt within 2 %,
actuator within 0.5 % in every case; the true value inside the 95 % interval for >= 90 % of the fitted
parameters over all cases; kv_strip reported as not identifiable.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fit_cases import CASES, NOMINAL_PATCH_KV_PA_S, NOMINAL_STRIP_KV_PA_S, run_case  # noqa: E402

from labstand.fit import fit_archive  # noqa: E402

TOLERANCE = {"tension_N": 0.1, "patch_position_m": 0.1, "kv_scale": 2.0, "actuator_scale": 0.5}
UNITS = {"tension_N": "%", "patch_position_m": "mm", "kv_scale": "%", "actuator_scale": "%"}
EXTENDED = "tension,patch_position,kv_patch,kv_strip,patch_stiffness,actuator"


def error(name: str, value: float, truth: float) -> float:
    return (value - truth) * 1e3 if name == "patch_position_m" else 100.0 * (value / truth - 1.0)


def run(fidelity: str, directory: Path, chain: bool = True, bursts: bool = True) -> tuple[list[dict], float]:
    rows = []
    for k, case in enumerate(CASES):
        if fidelity == "high":
            case = replace(case, oversample=16, n_modes=127)
        t0 = time.perf_counter()
        run_ = run_case(case, directory / f"{fidelity}{k}")
        t_run = time.perf_counter() - t0
        t0 = time.perf_counter()
        fit = fit_archive(run_.archive, chain_response=chain, resample_bursts=bursts)
        t_fit = time.perf_counter() - t0
        r = fit.result
        truth = {"tension_N": run_.block_truth_N([p.x_m for p in r.points]), "patch_position_m": case.edge_m,
                 "kv_scale": case.kv_factor, "actuator_scale": case.actuator}
        row = {"case": case.name, "points": len(r.points), "resumed": run_.resumed,
               "flagged": [n for n, _ in fit.flagged_points], "down": list(r.downweighted_points),
               "sigma": r.sigma, "t_run": t_run, "t_fit": t_fit}
        for p in r.parameters:
            lo, hi = p.interval_95
            row[p.name] = (error(p.name, p.value, truth[p.name]), lo <= truth[p.name] <= hi)
        ext = fit_archive(run_.archive, free=EXTENDED, bootstrap=0, chain_response=chain)
        row["not_identifiable"] = ext.result.not_identifiable
        kvp = ext.result.parameter("kv_patch_Pa_s")
        row["kv_patch"] = error("kv_patch", kvp.value, case.kv_factor * NOMINAL_PATCH_KV_PA_S)
        kvs = ext.result.parameter("kv_strip_Pa_s")
        row["kv_strip"] = error("kv_strip", kvs.value, case.kv_factor * NOMINAL_STRIP_KV_PA_S) if kvs.identifiable else None
        row["patch_stiffness"] = error("ps", ext.result.parameter("patch_stiffness_scale").value, 1.0)
        rows.append(row)
        print(_line(row), flush=True)
    return rows, 0.0


def _line(row: dict) -> str:
    cells = [f"{row['case']:<20}", f"{row['points']:>3}", f"{row['resumed']:>2}",
             f"{','.join(map(str, row['flagged'])) or '-':>9}", f"{','.join(map(str, row['down'])) or '-':>5}"]
    for name in TOLERANCE:
        err, inside = row[name]
        cells.append(f"{err:+8.4f}{'' if inside else '*'}")
    kvs = "held" if row["kv_strip"] is None else f"{row['kv_strip']:+.1f}"
    cells += [f"{row['kv_patch']:+7.3f}", f"{kvs:>7}", f"{row['patch_stiffness']:+7.3f}",
              f"{row['sigma']:5.2f}", f"{row['t_run']:6.1f}", f"{row['t_fit']:5.2f}"]
    return " ".join(cells)


HEADER = (f"{'case':<20} {'pts':>3} {'rs':>2} {'flagged':>9} {'down':>5} {'T [%]':>9} {'x [mm]':>9} {'KV [%]':>9} "
          f"{'act [%]':>9} {'kvP [%]':>7} {'kvS [%]':>7} {'EIp [%]':>7} {'sigma':>5} {'run s':>6} {'fit s':>5}")
# columns: errors of the default fit (T, x, KV, act; * = truth outside the 95 % interval), then of the second
# fit with kv_patch, kv_strip and patch_stiffness free ('held': not identifiable, held at its prior)


def summary(rows: list[dict], fidelity: str) -> None:
    inside = [row[name][1] for row in rows for name in TOLERANCE]
    worst = {name: max(abs(row[name][0]) for row in rows) for name in TOLERANCE}
    met = all(worst[n] <= TOLERANCE[n] for n in TOLERANCE)
    print(f"{fidelity}: worst errors " + ", ".join(f"{n} {worst[n]:.4f} {UNITS[n]} (<= {TOLERANCE[n]:g})"
                                             for n in TOLERANCE) + f" -> {'met' if met else 'NOT met'}")
    print(f"{fidelity}: truth inside the 95 % interval for {sum(inside)} of {len(inside)} fitted parameters "
          f"({100 * sum(inside) / len(inside):.0f} %, target >= 90 %; * marks the misses); kv_strip not "
          f"identifiable in {sum('kv_strip_Pa_s' in r['not_identifiable'] for r in rows)} of {len(rows)} cases, "
          f"patch stiffness in {sum('patch_stiffness_scale' in r['not_identifiable'] for r in rows)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fidelity", choices=("default", "high", "both"), default="both")
    ap.add_argument("--no-chain", action="store_true", help="fit without the measurement chain's terms")
    ap.add_argument("--points-only", action="store_true", help="the bootstrap resamples points, not bursts")
    args = ap.parse_args()
    fidelities = ("default", "high") if args.fidelity == "both" else (args.fidelity,)
    with tempfile.TemporaryDirectory() as tmp:
        results = {}
        for fidelity in fidelities:
            print(f"-- simulated rig fidelity: {fidelity}")
            print(HEADER)
            results[fidelity], _ = run(fidelity, Path(tmp), chain=not args.no_chain, bursts=not args.points_only)
        for fidelity, rows in results.items():
            summary(rows, fidelity)


if __name__ == "__main__":
    main()
