"""Benchmark: the stand's controller per sample in Python, against the sample period it must meet.

The single-point loop has one sample period for: wait for the clock, read, compute, write. This prints
what the compute costs: ``LqgRuntime.step`` (labstand), the same law through python-control's discrete
``StateSpace.dynamics`` + ``output`` (the peer, same run), and the whole per-sample cost of the NI-DAQ
driver's loop against the nidaqmx fake (driver and watchdog overhead, no hardware) and of the simulated
rig's loop (strip, filter, ADC in virtual time).

Run: ``python bench/bench_control_loop.py [--fs 2000] [--modes 3] [--samples 20000]``. Not a timed test.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from labstand.control.chain import SignalChain
from labstand.control.discrete import LqgSpec, design_discrete_lqg
from labstand.control.lqr import LqrWeights
from labstand.control.runtime import LqgRuntime
from labstand.hal import LoopLimits
from labstand.model import StripDesign, StripModel

from _timing import best_of

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import control

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--fs", type=float, default=2000.0, help="loop rate [Hz]")
    parser.add_argument("--modes", type=int, default=3, help="design modes")
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    d = StripDesign()
    model = StripModel(replace(d, patch=replace(d.patch, actuator_scale=1383.0)), 64)
    chain = SignalChain(args.fs)
    lqg = design_discrete_lqg(model, chain, LqgSpec(weights=LqrWeights(r=1e-5), n_modes=args.modes,
                                                     sensor_x_m=0.1142))
    y = 1e-3 * np.random.default_rng(0).standard_normal(args.samples)
    period_us = 1e6 / args.fs
    n = args.samples

    def ours() -> None:
        rt = LqgRuntime(lqg)
        for v in y:
            rt.step(float(v))

    sys_c = control.ss(*lqg.state_space(), chain.dt_s)

    def peer() -> None:
        x = np.zeros(sys_c.nstates)
        for v in y:
            u = np.array([float(v)])
            sys_c.output(0, x, u)
            x = sys_c.dynamics(0, x, u)

    t_ours = best_of(ours, args.repeat) / n
    t_peer = best_of(peer, max(1, args.repeat // 2)) / n
    print(f"controller: {lqg.n_states} states ({args.modes} modes + {lqg.plant.n_filter} filter + "
          f"{lqg.plant.n_delay} delay) at {args.fs:g} Hz: sample period {period_us:.0f} us")
    print(f"{'per sample':<52} {'us':>8} {'of period':>10}")
    print(f"{'labstand LqgRuntime.step':<52} {1e6 * t_ours:>8.2f} {t_ours * args.fs:>10.2%}")
    print(f"{'python-control StateSpace.output + dynamics (peer)':<52} {1e6 * t_peer:>8.2f} "
          f"{t_peer * args.fs:>10.2%}   (ratio {t_ours / t_peer:.3f})")

    sys.path.insert(0, str(ROOT / "tests"))
    from fakes.fake_nidaqmx import FakeNi
    from labstand.drivers.nidaq import NiDaqDevice

    limits = LoopLimits(fs_Hz=args.fs, max_command_V=1.0)
    rt = LqgRuntime(lqg)
    n_ni = min(n, 5000)

    def ni_loop() -> None:
        ni = FakeNi()
        ni.calls = _Discard()
        dev = NiDaqDevice("Dev1", task_factory=ni.task_factory, device_info=ni.device_info)
        rt.reset()
        dev.run_loop(lambda k, inputs: rt.step(inputs["velocity"] * 1e-3), n_ni, args.fs, limits=limits)

    t_ni = best_of(ni_loop, max(1, args.repeat // 2)) / n_ni
    print(f"{'NI-DAQ driver loop on the nidaqmx fake (incl. step)':<52} {1e6 * t_ni:>8.2f} {t_ni * args.fs:>10.2%}")
    sim = _sim_loop_cost(lqg, args.fs, limits, min(n, 4000), args.repeat)
    if sim is not None:
        print(f"{'simulated rig loop, virtual time (incl. step)':<52} {1e6 * sim:>8.2f} {sim * args.fs:>10.2%}"
              f"   ({1 / (sim * args.fs):.2f} x the rig's real time)")
    print("A hardware-timed single-point loop also spends the DAQmx read and write calls of each sample (not "
          "measured here: no NI driver on this machine).")


class _Discard(list):
    """A call log that keeps nothing (the fake records every call; a bench must not grow a list)."""

    def append(self, item: object) -> None:  # noqa: D102 - list API
        pass


def _sim_loop_cost(lqg, fs: float, limits: LoopLimits, n: int, repeat: int) -> float | None:
    from labstand.rig import Rig

    rig_path = ROOT / "sessions" / "rigs" / "sim_pzt5h.toml"
    if not rig_path.exists():
        return None
    with Rig.open(rig_path) as rig:
        if not hasattr(rig.daq, "run_loop"):
            return None
        rt = LqgRuntime(lqg)
        sensitivity = float(rig.vibrometer.get_range())

        def loop() -> None:
            rt.reset()
            rig.daq.run_loop(lambda k, inputs: rt.step(inputs["velocity"] * sensitivity), n, fs, limits=limits)

        return best_of(loop, max(1, repeat // 2)) / n


if __name__ == "__main__":
    main()
