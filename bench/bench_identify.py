"""``labstand identify`` against sdypy-EMA's LSCF on the same FRF files, and the same on the real impact data.

Run: ``.venv/bin/python bench/bench_identify.py [--repeat 3]``.

The FRFs are those of tests/modal_data.py: six lightly damped modes (zeta 0.02 - 0.06 %) on 1 Hz lines to
1 kHz, accelerance per newton at 9 points with 0.5 % noise, written as a Test.Lab-style binary UFF 58b
and as CSV. Printed, from one run: the natural frequencies of the truth, of ``identify`` (from the UFF and
from the CSV, default settings: nothing told) and of sdypy-EMA (LSCF to order 60, poles chosen next to
our frequencies with a 4 Hz window, which it needs to be told), the largest difference to each, whether
the damping was flagged as not resolved by the 1 Hz lines, and the wall time of each (best of --repeat;
ours includes reading the file, the stabilization chart and the LSFD residues).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import modal_data as md  # noqa: E402

from _timing import best_of_with_result  # noqa: E402

from labstand.fit.identify import identify_source  # noqa: E402

IMPACT = ROOT.parent / "shared" / "realdata" / "impact_hammer"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    H = md.accelerance()
    with tempfile.TemporaryDirectory() as tmp:
        uff = md.write_testlab_uff(Path(tmp) / "beam.uff", H)
        csv = md.write_csv(Path(tmp) / "beam.csv", H)
        print(f"truth:             {np.round(md.TRUE_F_HZ, 3)} Hz, zeta {np.round(100 * md.TRUE_ZETA, 3)} %")
        ours = {}
        for name, path in (("UFF 58b", uff), ("CSV", csv)):
            t, result = best_of_with_result(lambda: identify_source(path), args.repeat)
            ident = result.sets[0]
            f = ident.frequencies_Hz
            ours[name] = f
            flags = sum(not m.damping_resolved for m in ident.modes)
            print(f"identify {name:<8} {np.round(f, 3)} Hz  max |rel err| vs truth "
                  f"{np.max(np.abs(f / md.TRUE_F_HZ - 1)):.1e}; damping not resolved: {flags}/{len(f)}; "
                  f"{1e3 * t:.0f} ms (orders 2..{ident.order})")
        t_peer, peer = best_of_with_result(lambda: md.sdypy_frequencies(H, ours["UFF 58b"]), args.repeat)
        rel = np.max(np.abs(ours["UFF 58b"] / peer - 1))
        print(f"sdypy-EMA LSCF     {np.round(peer, 3)} Hz  max |rel err| vs truth "
              f"{np.max(np.abs(peer / md.TRUE_F_HZ - 1)):.1e}; {1e3 * t_peer:.0f} ms (order 60, told where)")
        print(f"identify vs sdypy-EMA: max relative difference {rel:.1e} (acceptance 5e-4); time ratio "
              f"sdypy/ours {t_peer / best_of_with_result(lambda: identify_source(uff), 1)[0]:.1f}")
    if IMPACT.is_dir():
        t, result = best_of_with_result(lambda: identify_source(IMPACT, band_Hz=(0.0, 5000.0)), args.repeat)
        print(f"impact hammer (real, ../shared/realdata), 0-5000 Hz: {np.round(result.sets[0].frequencies_Hz, 1)} Hz "
              f"in {t:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
