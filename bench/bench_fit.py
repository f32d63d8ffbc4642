"""Time the fit of one 20-point archive, modal identification against sdypy-EMA, and Table 2 fits.

Run: ``.venv/bin/python bench/bench_fit.py [--repeat N]`` (set ``OPENBLAS_NUM_THREADS=1`` on a
shared machine: the model's matrices are small, and BLAS threads fighting for cores cost more
than they give). Every figure is the best of N runs in this process.

The archive is synthetic: the FRFs of a 256-element "true" strip whose tension, patch position
and Kelvin-Voigt damping differ from the nominal model (9.4 N, 18 mm, twice the damping), with 1 %
complex noise, written with :class:`labstand.archive.SessionArchive` as the orchestrator would.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, block_name, utc_now
from labstand.fit.archive_fit import fit_archive
from labstand.fit.frequencies import fit_frequency_table, paper_table
from labstand.fit.modal_id import identify_modes
from labstand.fit.update import DEFAULT_ELEMENTS
from labstand.model import StripDesign, StripModel

from _timing import best_of_with_result

X_M = np.linspace(0.01, 0.208, 20)
F_HZ = np.arange(0.0, 400.0001, 0.25)
NOMINAL = StripDesign()
TRUE = replace(NOMINAL, tension_N=9.4, kv_damping_Pa_s=8e3,
               patch=replace(NOMINAL.patch, leading_edge_m=0.018, kv_damping_Pa_s=6e5))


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
        return _sdypy_identify(EMA, H)


def _sdypy_identify(EMA, H: np.ndarray) -> np.ndarray:

    band = F_HZ > 0
    model = EMA.Model(frf=H[:, band], freq=F_HZ[band], lower=5, upper=325, pol_order_high=40, frf_form="mobility")
    model.get_poles(show_progress=False)
    # the pitfall: a wide f_window lets a spurious low pole win for mode 1; keep it tight
    model.select_closest_poles([67.0, 208.0, 274.0], f_window=3)
    return np.asarray(model.nat_freq)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    H, coh = synthetic_frfs()
    truth = StripModel(TRUE, 256).modes(3)
    print(f"truth: {np.round(truth.frequencies_Hz, 3)} Hz, zeta {np.round(100 * truth.damping_ratios, 3)} %")

    t_ours, ident = best_of_with_result(lambda: identify_modes(F_HZ, H, x_m=X_M, band_Hz=(5.0, 325.0), coherence=coh),
                            args.repeat)
    print(f"labstand LSCF+LSFD (orders 2..40, 20 points): {1e3 * t_ours:7.1f} ms  "
          f"f = {np.round(ident.frequencies_Hz, 3)} Hz")
    try:
        t_peer, f_peer = best_of_with_result(lambda: sdypy_identify(H), args.repeat)
        print(f"sdypy-EMA LSCF + select_closest_poles:        {1e3 * t_peer:7.1f} ms  f = {np.round(f_peer, 3)} Hz"
              f"  (ratio peer/labstand {t_peer / t_ours:.1f})")
    except ImportError:
        print("sdypy-EMA not installed: no peer timing")

    with tempfile.TemporaryDirectory() as tmp:
        write_archive(Path(tmp) / "s", H, coh)
        free = "tension,patch_position,kv_damping,actuator"
        t_fit, fit = best_of_with_result(lambda: fit_archive(Path(tmp) / "s", free=free), args.repeat)
        r = fit.result
        print(f"fit of one 20-point archive ({free}; {r.n_lines} lines, {DEFAULT_ELEMENTS} elements, "
              f"direct): {t_fit:.2f} s "
              f"(target < 5 s); model evaluations {r.stage_nfev}")
        for p in r.parameters:
            print(f"  {p.name:<18} {p.value:.6g} ± {p.std:.2g} {p.unit}")
        print("  MAC of modes 1-3:", [round(m.mac, 5) for m in r.modes], f"residual sigma {r.sigma:.3f}")
        t64, fit64 = best_of_with_result(lambda: fit_archive(Path(tmp) / "s", free=free, n_elements=64), args.repeat)
    print(f"same with 64 elements: {t64:.2f} s, " + ", ".join(
        f"{p.name} {p.value:.6g}" for p in fit64.result.parameters) + f", residual sigma {fit64.result.sigma:.3f}")

    for cal in ([10.5], None):
        t_tab, res = best_of_with_result(lambda: fit_frequency_table(paper_table(), calibrate_on=cal), args.repeat)
        which = "prediction" if cal else "all"
        print(f"Table 2 fit calibrated on {cal or 'all tensions'}: {t_tab:.2f} s, worst error "
              f"{res.worst_error_pct(which):.2f} % ({which})")


if __name__ == "__main__":
    main()
