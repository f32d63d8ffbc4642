"""Simulated points vs the real rig, in continuous simulated time (the strip rings on from burst to burst).

Two configurations of one point, each as the sessions play it: the dry run's burst chirp (5 bursts of 16 s
records, sweep in the first 4 s) and sessions/periodic.toml's periodic chirp (one burst of 3 + 4 periods of
4 s), at fs = 2048 Hz, 2 channels, oversample 4, on sessions/rigs/sim.toml's world. Real time for a point =
the bursts + the DAQ overheads + settle + the stage move to the next of 20 points; plus, on top, one
ranging burst (auto-range) as measure_point fires it. Prints wall time, real time and the factor (target
>= 200x). The first point also builds the true model and its plant.
Run:  .venv/bin/python bench/bench_sim.py      (OPENBLAS_NUM_THREADS=1 on a shared machine)
"""

from __future__ import annotations

import time
from pathlib import Path

import scipy.signal  # noqa: F401  (the simulated rig's filters need it: its 1.1 s import is start-up, not a point's work)

from labstand.rig import Rig
from labstand.scan import load_session
from labstand.sim.backends import factory, world_of

ROOT = Path(__file__).resolve().parents[1]
SETTLE_S = 0.5          # the sessions' acquisition.settle_s


def point_cost(session_file: str) -> tuple[str, list[tuple[str, float]], float]:
    plan = load_session(ROOT / "sessions" / session_file).plan
    fs, n = plan.acquisition.fs_Hz, plan.burst_samples
    drive = plan.drive_waveform()
    bursts = plan.acquisition.averages + 1          # the averages and one ranging burst
    with Rig.open(ROOT / "sessions" / "rigs" / "sim.toml", backends={"sim": factory}) as rig:
        world = world_of(rig)
        stage = rig.scan_stage
        rig.check_drive(drive, fs)
        rig.chirp_source.load(drive, fs)
        rig.chirp_source.arm()
        stage.move_to(0.010)
        move_s = stage.travel_time_s(0.2 / 19) + world.stage.settle_s
        results = []
        for label, x in (("point 1 (builds the true model)", 0.0205), ("point 2", 0.031), ("point 3", 0.0415)):
            wall0, cpu0 = time.perf_counter(), time.process_time()
            stage.move_to(x)
            world.clock.sleep(SETTLE_S)
            for _ in range(bursts):
                rig.daq.acquire(n, fs, fire=rig.chirp_source.fire, timeout_s=n / fs + 5.0)
            results.append((label, time.perf_counter() - wall0, time.process_time() - cpu0))
    real_s = bursts * (n / fs + world.daq.overhead_s) + SETTLE_S + move_s
    what = (f"{session_file}: {bursts} bursts x {n / fs:g} s at {fs:g} Hz, 2 channels, oversample "
            f"{world.config.oversample}, {world.config.n_elements} elements, {world.config.n_modes or 30} modes")
    return what, results, real_s


def main() -> None:
    for session_file in ("dry_run.toml", "periodic.toml"):
        what, results, real_s = point_cost(session_file)
        print(what)
        for label, wall, cpu in results:
            print(f"  {label:34s} wall {wall * 1e3:7.1f} ms (cpu {cpu * 1e3:7.1f} ms)   real {real_s:5.1f} s   "
                  f"factor {real_s / wall:5.0f}x (cpu {real_s / cpu:5.0f}x)")


if __name__ == "__main__":
    main()
