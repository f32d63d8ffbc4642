"""Benchmark: labstand's LQR design vs python-control's ``lqr`` on the same modal matrices.

Run: ``python bench/bench_lqr.py [--modes 10 20 30] [--repeat 20]``. Not a timed test.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from labstand.control.lqr import LqrWeights, design_lqr
from labstand.model import StripDesign, StripModel

from _timing import best_of


def main() -> None:
    import control

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--modes", type=int, nargs="+", default=[10, 20, 30])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--actuator-scale", type=float, default=1e4)
    args = parser.parse_args()
    d = StripDesign()
    model = StripModel(replace(d, patch=replace(d.patch, actuator_scale=args.actuator_scale)), 128)
    weights = LqrWeights()
    print(f"LQR design, q1={weights.q1:g} q2={weights.q2:g} r={weights.r:g}, actuator_scale "
          f"{args.actuator_scale:g}, best of {args.repeat}")
    print(f"{'modes':>5} {'labstand [ms]':>13} {'control.lqr [ms]':>16} {'ratio':>7} {'max |dK|/|K|':>12}")
    for n in args.modes:
        design = design_lqr(model, weights, n)  # warms the model's mode cache: time the design only
        ours = best_of(lambda: design_lqr(model, weights, n), args.repeat)
        R = np.array([[weights.r]])
        theirs = best_of(lambda: control.lqr(design.A, design.B, design.Q, R), args.repeat)
        K, _, _ = control.lqr(design.A, design.B, design.Q, R)
        diff = np.abs(design.gain_modal - K).max() / np.abs(K).max()
        print(f"{n:>5} {1e3 * ours:>13.3f} {1e3 * theirs:>16.3f} {ours / theirs:>7.2f} {diff:>12.1e}")
    print("labstand's time includes building the modal model and mapping the gain to the full state.")


if __name__ == "__main__":
    main()
