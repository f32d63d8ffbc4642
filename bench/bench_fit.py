"""Time the fit of one 20-point archive: analytic sensitivities against finite differences, our bounded
Levenberg-Marquardt against scipy's least_squares, ``labstand fit`` as a process, identification against
sdypy-EMA, and the Table 2 fits.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_fit.py [--repeat N]`` (one BLAS thread: the
matrices are small, and threads fighting for the cores of a shared machine cost more than they give).
Every figure is the best of N runs in this process; the process figures are wall times of subprocesses
(start-up and imports included), best of N.

The archive is synthetic: the FRFs of a 256-element "true" strip whose tension, patch position and
Kelvin-Voigt damping differ from the nominal model (9.4 N, 18 mm, twice the damping), with 1 % complex
noise, written with :class:`labstand.archive.SessionArchive` as the orchestrator would. Its load-cell
readings all say 9.4 N, so the default fit (``tension_model='loadcell'``) carries 19 per-point tension
offsets besides the four parameters; ``tension_model='block'`` is the four alone.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, block_name, utc_now
from labstand.campaign.engine import BLAS_THREAD_VARIABLES
from labstand.fit.archive_fit import fit_archive
from labstand.fit.frequencies import fit_frequency_table, paper_table
from labstand.fit.frf_model import FrfModel
from labstand.fit.lsq import least_squares_bounded
from labstand.fit.modal_id import identify_modes
from labstand.fit.parameters import ParameterVector
from labstand.fit.update import DEFAULT_ELEMENTS
from labstand.model import StripDesign, StripModel

from _timing import best_of_with_result

ROOT = Path(__file__).resolve().parents[1]
X_M = np.linspace(0.01, 0.208, 20)
F_HZ = np.arange(0.0, 400.0001, 0.25)
NOMINAL = StripDesign()
TRUE = replace(NOMINAL, tension_N=9.4, kv_damping_Pa_s=8e3,
               patch=replace(NOMINAL.patch, leading_edge_m=0.018, kv_damping_Pa_s=6e5))
FREE = "tension,patch_position,kv_damping,actuator"


def synthetic_frfs(noise_rel: float = 0.01, n_avg: int = 5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    H = StripModel(TRUE, 256).frf(X_M, F_HZ[1:], drive="amplifier", amplifier_gain=100.0)  # per monitor volt
    rng = np.random.default_rng(seed)
    H = H * (1 + noise_rel * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2))
    coh = np.full(H.shape, 1.0 / (1.0 + n_avg * noise_rel ** 2))
    return (np.hstack([np.full((X_M.size, 1), np.nan + 0j), H]),
            np.hstack([np.zeros((X_M.size, 1)), coh]))


def write_archive(directory: Path, H: np.ndarray, coh: np.ndarray) -> None:
    plan = ArchivePlan(x_m=tuple(X_M), tensions_N=(10.5,), details={"averages": 5})
    bursts = BurstData(fs_Hz=1024.0, drive_command_V=np.zeros((1, 4)), drive_monitor_V=np.zeros((1, 4)),
                       velocity_m_s=np.zeros((1, 4)))
    now = utc_now()
    with SessionArchive.create(directory, session_config={"name": "bench"},
                               rig_config={"amplifier": {"gain": 50.0, "monitor_ratio": 0.01}}, seed=0,
                               simulated=True, identities={}, plan=plan) as archive:
        for i, x in enumerate(X_M):
            frf = FrfData(f_Hz=F_HZ, H1=H[i], H2=H[i], coherence=coh[i])
            attempt = Attempt(bursts=bursts, frf=frf, passed=True, reason="", min_coherence=0.999,
                              tension_before_N=9.4, tension_after_N=9.4, vibrometer_range_m_s_per_V=0.005,
                              started_utc=now, finished_utc=now)
            archive.write_point(PointRecord(block_name(10.5), 10.5, i, float(x), "ok", "", (attempt,)))


def sdypy_identify(H: np.ndarray) -> np.ndarray:
    from sdypy import EMA

    with contextlib.redirect_stderr(io.StringIO()):  # its progress bars ignore show_progress
        band = F_HZ > 0
        model = EMA.Model(frf=H[:, band], freq=F_HZ[band], lower=5, upper=325, pol_order_high=40,
                          frf_form="mobility")
        model.get_poles(show_progress=False)
        # the pitfall: a wide f_window lets a spurious low pole win for mode 1; keep it tight
        model.select_closest_poles([67.0, 208.0, 274.0], f_window=3)
        return np.asarray(model.nat_freq)


def fit_line(label: str, t: float, fit) -> str:
    r = fit.result
    values = ", ".join(f"{p.name} {p.value:.7g}" for p in r.parameters)
    return (f"{label:<44} {t:6.3f} s  model evaluations {r.stage_nfev}; {values}; sigma {r.sigma:.3f}")


def solver_comparison(H: np.ndarray, coh: np.ndarray, repeat: int) -> None:
    """Stage 3 alone (the FRF residual of the block model) by our solver and by scipy's, same start."""
    from scipy.optimize import least_squares

    ident = identify_modes(F_HZ, H, x_m=X_M, band_Hz=(5.0, 325.0), coherence=coh)
    lines = np.flatnonzero((F_HZ >= 5) & (F_HZ <= 325))[::3]
    vec = ParameterVector(TRUE.with_tension(9.45), ("tension_N", "patch_position_m", "kv_scale", "actuator_scale"))
    W = np.sqrt(2 * 5 * coh[:, lines] / (1 - coh[:, lines]))
    Hl = H[:, lines]
    lo, hi = vec.bounds_vector()
    theta0 = vec.to_vector(vec.initial)
    theta0[3] += np.log(2.0)  # FRFs are per monitor volt: x100 PZT volts, the model starts at x50

    def problem():
        model = FrfModel(vec, X_M, F_HZ[lines], n_elements=DEFAULT_ELEMENTS, input_scale=50.0)

        def both(th):
            out = model.evaluate(th)
            e = W * np.log(out.H / Hl)
            Jc = W[..., None] * out.jacobian / out.H[..., None]
            return (np.concatenate([e.real.ravel(), e.imag.ravel()]),
                    np.vstack([Jc.real.reshape(-1, th.size), Jc.imag.reshape(-1, th.size)]))
        return both

    def ours():
        return least_squares_bounded(theta0, lo, hi, fun_and_jac=problem(), max_nfev=60)

    def scipy_trf():
        both = problem()
        cache = {}

        def get(th):
            key = th.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = both(th)
            return cache[key]
        return least_squares(lambda th: get(th)[0], theta0, jac=lambda th: get(th)[1], bounds=(lo, hi), x_scale=1.0)

    t_ours, a = best_of_with_result(ours, repeat)
    t_scipy, b = best_of_with_result(scipy_trf, repeat)
    print(f"stage 3 alone, {lines.size} lines, 4 parameters: labstand.fit.lsq {t_ours:.3f} s ({a.nfev} evaluations, "
          f"cost {a.cost:.6g}); scipy least_squares (trf) {t_scipy:.3f} s ({b.nfev} evaluations, cost {b.cost:.6g}); "
          f"largest difference of the solutions {np.max(np.abs(vec.to_values(a.x) / vec.to_values(b.x) - 1)):.1e} "
          f"(relative); ident {ident.n_modes} modes")
    for module in ("scipy.linalg", "scipy.optimize"):
        _, out = best_of_with_result(lambda: subprocess.run(
            [sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True, text=True), repeat)
        total = [ln for ln in out.stderr.splitlines() if ln.rstrip().endswith(f"| {module}")]
        us = int(total[-1].split("|")[1]) if total else 0
        print(f"  import {module}: {us / 1e3:.0f} ms (cumulative, python -X importtime)")


def evaluation_costs(repeat: int) -> None:
    """One model evaluation at 4 parameters, 20 points x 427 lines: values, values + Jacobian, and the
    direct solve of the whole model at every line (what one evaluation cost before the fast model)."""
    lines = np.flatnonzero((F_HZ >= 5) & (F_HZ <= 325))[::3]
    vec = ParameterVector(TRUE, ("tension_N", "patch_position_m", "kv_scale", "actuator_scale"))
    model = FrfModel(vec, X_M, F_HZ[lines], n_elements=DEFAULT_ELEMENTS, input_scale=50.0)
    theta = vec.to_vector(vec.initial)
    model.evaluate(theta)
    step = iter(range(10 ** 6))
    t_val, _ = best_of_with_result(lambda: model.evaluate(theta + 1e-9 * next(step), jacobian=False), 5 * repeat)
    t_jac, _ = best_of_with_result(lambda: model.evaluate(theta + 1e-9 * next(step)), 5 * repeat)
    t_old, _ = best_of_with_result(lambda: StripModel(TRUE, DEFAULT_ELEMENTS).frf(X_M, F_HZ[lines],
                                                                                  amplifier_gain=50.0), repeat)
    print(f"one model evaluation, 20 points x {lines.size} lines, {DEFAULT_ELEMENTS} elements: values "
          f"{1e3 * t_val:.1f} ms; values + analytic Jacobian (4 parameters) {1e3 * t_jac:.1f} ms; the same by "
          f"forward differences {1e3 * 5 * t_val:.1f} ms (5 evaluations; ratio {5 * t_val / t_jac:.1f}); "
          f"StripModel.frf direct solve at every line {1e3 * t_old:.0f} ms (values only; by finite differences "
          f"{5 * t_old / t_jac:.0f} x the analytic Jacobian)")


def process_time(argv: list[str], repeat: int, env: dict | None = None) -> tuple[float, dict]:
    t, proc = best_of_with_result(lambda: subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, env=env),
                                  repeat)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed: {proc.stderr}")
    return t, json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-dry-run", action="store_true", help="skip the dry-run session and its fit")
    args = ap.parse_args()
    H, coh = synthetic_frfs()
    truth = StripModel(TRUE, 256).modes(3)
    print(f"truth: {np.round(truth.frequencies_Hz, 3)} Hz, zeta {np.round(100 * truth.damping_ratios, 3)} %")

    t_ours, ident = best_of_with_result(lambda: identify_modes(F_HZ, H, x_m=X_M, band_Hz=(5.0, 325.0),
                                                               coherence=coh), args.repeat)
    print(f"labstand LSCF+LSFD (orders 2..40, 20 points): {1e3 * t_ours:7.1f} ms  "
          f"f = {np.round(ident.frequencies_Hz, 3)} Hz")
    try:
        t_peer, f_peer = best_of_with_result(lambda: sdypy_identify(H), args.repeat)
        print(f"sdypy-EMA LSCF + select_closest_poles:        {1e3 * t_peer:7.1f} ms  f = {np.round(f_peer, 3)} Hz"
              f"  (ratio peer/labstand {t_peer / t_ours:.1f})")
    except ImportError:
        print("sdypy-EMA not installed: no peer timing")

    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "s"
        write_archive(archive, H, coh)
        print(f"fit of one 20-point archive ({FREE}; {DEFAULT_ELEMENTS} elements):")
        t_a, fit_a = best_of_with_result(lambda: fit_archive(archive, free=FREE, tension_model="block",
                                                             bootstrap=0), args.repeat)
        print(fit_line("  4 parameters, analytic sensitivities", t_a, fit_a))
        t_fd, fit_fd = best_of_with_result(lambda: fit_archive(archive, free=FREE, tension_model="block",
                                                               bootstrap=0, jacobian="fd"), args.repeat)
        print(fit_line("  4 parameters, finite differences", t_fd, fit_fd)
              + f"  (ratio fd/analytic {t_fd / t_a:.1f})")
        diff = max(abs(p.value / q.value - 1) for p, q in zip(fit_a.result.parameters, fit_fd.result.parameters))
        print(f"  analytic and finite-difference fits agree to {diff:.1e} (relative)")
        t_d, fit_d = best_of_with_result(lambda: fit_archive(archive, free=FREE), args.repeat)
        r = fit_d.result
        print(fit_line("  defaults (per-point tensions, 200 bootstrap)", t_d, fit_d))
        for p in r.parameters:
            print(f"    {p.name:<18} {p.value:.6g} ± {p.std:.2g} (model form {p.std_model_form:.2g}) "
                  f"95 % [{p.interval_95[0]:.6g}, {p.interval_95[1]:.6g}] {p.unit}")
        t_cli, doc = process_time([sys.executable, "-m", "labstand.cli", "fit", str(archive), "--free", FREE,
                                   "--json"], args.repeat)
        print(f"  labstand fit ARCHIVE --json (a process, defaults): {t_cli:.2f} s wall; elapsed_s in its JSON "
              f"{doc.get('elapsed_s', float('nan')):.2f} s; ratio to the 4-parameter analytic fit {t_cli / t_a:.2f}")
        solver_comparison(H, coh, args.repeat)
        evaluation_costs(args.repeat)

    if not args.no_dry_run:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "dry"
            subprocess.run([sys.executable, "-m", "labstand.cli", "run", str(ROOT / "sessions" / "dry_run.toml"),
                            "--out", str(out), "--quiet", "--no-report"], check=True, cwd=ROOT, capture_output=True)
            t_dry, doc = process_time([sys.executable, "-m", "labstand.cli", "fit", str(out), "--json"], args.repeat)
            t_imp, _ = best_of_with_result(lambda: subprocess.run(
                [sys.executable, "-c", "import labstand.cli.fit, labstand.fit.archive_fit"], check=True), args.repeat)
            print(f"labstand fit <dry-run archive> --json: {t_dry:.2f} s wall (target <= 2 s), of which start-up and "
                  f"imports {t_imp:.2f} s; elapsed_s {doc['elapsed_s']:.2f} s (fit {doc['fit_elapsed_s']:.2f} s); "
                  + ", ".join(f"{k} {v['value']:.6g}" for k, v in doc["parameters"].items()))
            # the command runs on one BLAS thread unless the environment says otherwise (here: two, this
            # machine's cores); what reading the bursts for the bootstrap costs
            threads = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
            threads.update({k: "2" for k in BLAS_THREAD_VARIABLES})
            t_thr, doc_thr = process_time([sys.executable, "-m", "labstand.cli", "fit", str(out), "--json"],
                                          args.repeat, env=threads)
            t_points, doc_p = process_time([sys.executable, "-m", "labstand.cli", "fit", str(out), "--json",
                                            "--bootstrap-points-only"], args.repeat)
            print(f"  the same with 2 BLAS threads: {t_thr:.2f} s wall (elapsed_s {doc_thr['elapsed_s']:.2f} s); "
                  f"with --bootstrap-points-only: {t_points:.2f} s wall (elapsed_s {doc_p['elapsed_s']:.2f} s)")

    for cal in ([10.5], None):
        t_tab, res = best_of_with_result(lambda: fit_frequency_table(paper_table(), calibrate_on=cal), args.repeat)
        which = "prediction" if cal else "all"
        print(f"Table 2 fit calibrated on {cal or 'all tensions'}: {t_tab:.2f} s, worst error "
              f"{res.worst_error_pct(which):.2f} % ({which})")


if __name__ == "__main__":
    main()
