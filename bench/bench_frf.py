"""Time labstand's H1/H2/coherence against pyFRF and scipy.signal on the same records.

Run: ``.venv/bin/python bench/bench_frf.py [--repeat N]``. Every figure is the best of N runs
measured in this process, so the ratios compare like with like on this machine. The checks
before timing make sure all three compute the same numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import scipy.signal

from labstand.io import read_npy_records
from labstand.signals.frf import estimate_frf

from _timing import best_of

IMPACT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "impact_hammer"


def synthetic(n_rec: int = 10, n_ch: int = 2, n: int = 16384, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = rng.standard_normal((n_rec, n))
    x = np.stack([scipy.signal.lfilter([0.2, 0.1], [1.0, -1.6, 0.9], f),
                  scipy.signal.lfilter([0.5], [1.0, -0.3], f)][:n_ch], axis=1)
    return f, x + 0.05 * rng.standard_normal(x.shape)


def pyfrf_h1(f, x, fs):
    import pyFRF
    return pyFRF.FRF(int(round(fs)), exc=f, resp=x, exc_type="f", resp_type="d",
                     window="none").get_FRF(frf_estimator="H1", frf_form="receptance")


def pyfrf_all(f, x, fs):
    import pyFRF
    p = pyFRF.FRF(int(round(fs)), exc=f, resp=x, exc_type="f", resp_type="d", window="none")
    return (p.get_FRF(frf_estimator="H1", frf_form="receptance"),
            p.get_FRF(frf_estimator="H2", frf_form="receptance"), p.get_coherence())


def scipy_all(f, x, fs):
    n = f.shape[-1]
    kw = dict(fs=fs, window="boxcar", nperseg=n, noverlap=0, detrend="constant")
    _, Pff = scipy.signal.welch(f, **kw)
    _, Pxx = scipy.signal.welch(x, **kw)
    _, Pfx = scipy.signal.csd(f[:, None, :], x, **kw)
    Pff, Pxx, Pfx = Pff.mean(0), Pxx.mean(0), Pfx.mean(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return Pfx / Pff, Pxx / np.conj(Pfx), np.abs(Pfx) ** 2 / (Pff * Pxx)


def check_same(f, x, fs) -> float:
    est = estimate_frf(f, x, fs)
    H1_py = pyfrf_h1(f, x, fs)[:, 0, :]
    H1_sp = scipy_all(f, x, fs)[0]
    worst = max(np.max(np.abs(est.H1[:, 1:] - H1_py[:, 1:]) / np.abs(H1_py[:, 1:])),
                np.max(np.abs(est.H1[:, 1:] - H1_sp[:, 1:]) / np.abs(H1_sp[:, 1:])))
    return float(worst)


#: README and issue 5: H1 agrees with pyFRF (and scipy.signal) to this relative difference.
AGREEMENT_REL = 1e-10


def run(name: str, f: np.ndarray, x: np.ndarray, fs: float, repeat: int) -> bool:
    shape = f"{x.shape[0]} records x {x.shape[1]} ch x {x.shape[2]} samples"
    worst = check_same(f, x, fs)
    print(f"\n{name}: {shape}  (max rel. H1 difference to pyFRF/scipy: {worst:.1e})")
    t_ours = best_of(lambda: estimate_frf(f, x, fs), repeat)
    t_py_h1 = best_of(lambda: pyfrf_h1(f, x, fs), repeat)
    t_py_all = best_of(lambda: pyfrf_all(f, x, fs), repeat)
    t_sp = best_of(lambda: scipy_all(f, x, fs), repeat)
    print(f"  labstand estimate_frf (H1+H2+coh) : {t_ours * 1e3:8.2f} ms")
    print(f"  pyFRF H1 only                     : {t_py_h1 * 1e3:8.2f} ms   ours/pyFRF(H1)     = {t_ours / t_py_h1:.2f}")
    print(f"  pyFRF H1+H2+coherence             : {t_py_all * 1e3:8.2f} ms   ours/pyFRF(all)    = {t_ours / t_py_all:.2f}")
    print(f"  scipy.signal welch+csd            : {t_sp * 1e3:8.2f} ms   ours/scipy.signal  = {t_ours / t_sp:.2f}")
    if not worst < AGREEMENT_REL:
        print(f"  FAIL: H1 differs from pyFRF/scipy by {worst:.1e} > {AGREEMENT_REL:g}")
    return worst < AGREEMENT_REL


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs per figure (best is kept)")
    args = parser.parse_args()
    f, x = synthetic()
    agree = run("synthetic bursts", f, x, 16384.0, args.repeat)
    if IMPACT.is_dir():
        data = read_npy_records(IMPACT)
        agree &= run("impact hammer (real)", data.drive, data.responses, data.fs_Hz, args.repeat)
    else:
        print(f"\nimpact hammer data not found at {IMPACT}: skipped")
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
