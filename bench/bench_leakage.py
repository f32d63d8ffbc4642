"""Leakage against test time: the mode-1 peak H1 of burst chirps and periodic excitations on the simulated rig.

One point (x = 114 mm) of the simulated strip in the lab's air (mode 1: 72 Hz, zeta ~0.12 %, tau ~1.9 s),
its noise on, continuous time (every burst starts from the last one's tail). Each row spends a test time
on bursts of one excitation and compares H1 at the mode-1 peak line with the true model's FRF there;
``leakage`` is the gate's measure (labstand.signals.leakage: the end decay of a burst, the transient left
in a periodic response), ``--plan`` what ``labstand run --plan`` predicts from the nominal model. Prints
the table and a bar chart of the bias. (Simulation speed: bench/bench_sim.py.)

Run:  .venv/bin/python bench/bench_leakage.py
"""

from __future__ import annotations

import math

import numpy as np

from labstand.scan import AcquisitionSettings, ChirpSpec, QualityGate, ScanPlan
from labstand.scan.leakage import slowest_modes
from labstand.signals import estimate_frf
from labstand.signals.leakage import end_decay, periodicity_error
from labstand.signals.periodic import kept_periods
from labstand.sim.config import WorldConfig
from labstand.sim.world import SimWorld

FS_HZ = 2048.0
X_M = 0.114

#: (label, excitation, record or period [s], bursts)
CASES = (
    ("burst chirp, 4 s record (the paper's)", ChirpSpec(), 4.0, 10),
    ("burst chirp, 8 s record", ChirpSpec(), 8.0, 5),
    ("burst chirp, 16 s, sweep 4 s (dry run)", ChirpSpec(burst_fraction=0.25), 16.0, 3),
    ("periodic chirp, 2 + 8 periods of 4 s", ChirpSpec(kind="periodic_chirp", transient_periods=2, periods=8), 4.0, 1),
    ("multisine, 2 + 8 periods of 4 s", ChirpSpec(kind="multisine", transient_periods=2, periods=8), 4.0, 1),
    ("periodic chirp, 3 + 4 periods (periodic.toml)", ChirpSpec(kind="periodic_chirp", transient_periods=3, periods=4),
     4.0, 1),
)


def measure(spec: ChirpSpec, record_s: float, bursts: int) -> tuple[float, float, float]:
    """(test time [s], |H1 / H_true - 1| at the mode-1 peak line, leakage measure)."""
    world = SimWorld(WorldConfig(seed=5, laser_x_m=X_M))
    n = int(record_s * FS_HZ)
    u = spec.waveform(FS_HZ, n)
    world.drive, world.drive_armed = (u, FS_HZ), True
    recs = [world.acquire(u.size, FS_HZ) for _ in range(bursts)]
    mon = np.array([r["drive_monitor"].samples for r in recs]) / world.amplifier.monitor_ratio
    vel = np.array([r["velocity"].samples for r in recs]) * world.range_m_s_per_V
    if spec.is_periodic:
        leak = periodicity_error(vel, n, spec.transient_periods, spec.periods)
        mon = kept_periods(mon, n, spec.transient_periods, spec.periods).reshape(-1, n)
        vel = kept_periods(vel, n, spec.transient_periods, spec.periods).reshape(-1, n)
    else:
        leak = end_decay(vel)
    est = estimate_frf(mon, vel, FS_HZ)
    band = np.flatnonzero((est.f_Hz > 65) & (est.f_Hz < 80))
    i = band[np.argmax(np.abs(est.H1[0][band]))]
    truth = world.model().frf([X_M], [est.f_Hz[i]], drive="pzt")[0, 0]
    return bursts * u.size / FS_HZ, float(abs(est.H1[0][i] / truth - 1)), leak


def plan_verdict(spec: ChirpSpec, record_s: float) -> str:
    plan = ScanPlan(x_m=(X_M,), excitation=spec, acquisition=AcquisitionSettings(record_s=record_s),
                    quality=QualityGate())
    (mode,) = slowest_modes(plan)
    return f"needs {mode.needed_s:4.1f} s, has {mode.available_s:4.1f} s" + ("  WARNS" if mode.short else "")


def main() -> None:
    print(f"mode-1 peak H1 on the simulated strip at x = {X_M * 1e3:.0f} mm (air 1.2 kg/m^3, noise on)")
    print(f"{'excitation':47s} {'test time':>9} {'bias':>9} {'leakage':>9}  --plan")
    rows = []
    for label, spec, record_s, bursts in CASES:
        test_s, bias, leak = measure(spec, record_s, bursts)
        rows.append((label, bias))
        leak_text = "-" if math.isnan(leak) else f"{100 * leak:.3f}%"
        print(f"{label:47s} {test_s:8.0f}s {100 * bias:8.3f}% {leak_text:>9}  {plan_verdict(spec, record_s)}")
    print("\nbias at the mode-1 peak (log scale, one # per factor of 2 above 0.01 %):")
    for label, bias in rows:
        bar = "#" * max(0, int(round(math.log2(max(bias, 1e-6) / 1e-4))) + 1)
        print(f"  {label:47s} {bar} {100 * bias:.3f}%")


if __name__ == "__main__":
    main()
