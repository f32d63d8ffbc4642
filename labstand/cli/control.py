"""``labstand lqr``: design the bimorph LQR, check it on the full model, simulate, sweep, rank sensors."""

from __future__ import annotations

import logging

import numpy as np

from labstand.cli.common import add_command, emit_json, finite_float, positive_int
from labstand.control.lqg import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE, DEFAULT_RANK_MODES
from labstand.control.lqr import DEFAULT_DESIGN_MODES, PAPER_Q1, PAPER_Q2, PAPER_R, LqrWeights
from labstand.control.study import LqrStudy, StudyConfig, run_study

log = logging.getLogger(__name__)


def _fmt_s(value: float | None, record_s: float) -> str:
    return f"> {record_s:g} s" if value is None else f"{value:.3f} s"


def _fmt_v(value: float | None) -> str:
    return "unstable" if value is None else f"{value:.4g} V"


def _print_table(study: LqrStudy) -> None:
    d = study.as_dict()
    c = study.config
    rec = c.t_end_s
    print(f"LQR of the strip at {c.tension_N:g} N: q1={c.weights.q1:g} q2={c.weights.q2:g} "
          f"r={c.weights.r:g}, {c.n_modes}-mode design, checked on the {c.n_elements}-element full model")
    print(f"actuator kappa = {d['actuator_moment_per_volt_Nm_per_V']:.3e} N m/V "
          f"(actuator_scale {c.actuator_scale:g} x Table 1's {d['table1_moment_per_volt_Nm_per_V']:.3e})")
    print(f"Riccati residual (relative) {d['riccati_residual_rel']:.1e}; full-order closed loop "
          f"{'STABLE' if d['full_order']['stable'] else 'UNSTABLE'}, max Re = "
          f"{d['full_order']['max_real_part_1_s']:.4g} 1/s (open loop {d['full_order']['open_loop_max_real_part_1_s']:.4g})")
    print(f"\n{'mode':>4} {'in design':>9} {'f open [Hz]':>11} {'zeta open':>9} {'f closed [Hz]':>13} "
          f"{'zeta closed':>11}")
    for m in study.check.modes:
        print(f"{m.mode:>4} {'yes' if m.modelled else 'spill':>9} {m.open_frequency_Hz:>11.2f} "
              f"{m.open_damping_ratio:>9.5f} {m.closed_frequency_Hz:>13.2f} {m.closed_damping_ratio:>11.5f}")
    print("\nresponse to w(0) = sin(3 pi x/L)/256 (energy: E < 1 % E0; envelope: max|w| < 2 % of initial)")
    print(f"{'':>12} {'energy':>10} {'envelope':>10} {'peak V':>10}")
    print(f"{'open loop':>12} {_fmt_s(d['open_loop_settling_time_s'], rec):>10} "
          f"{_fmt_s(d['open_loop_settling_time_envelope_s'], rec):>10} {'0 V':>10}")
    print(f"{'closed loop':>12} {_fmt_s(d['settling_time_s'], rec):>10} "
          f"{_fmt_s(d['settling_time_envelope_s'], rec):>10} {_fmt_v(d['peak_voltage_V']):>10}")
    print(f"{'paper':>12} {d['paper']['settling_time_s']:>8.2f} s {'':>10} {d['paper']['peak_voltage_V']:>8.0f} V")
    paper = d["paper"]
    t_ratio, v_ratio = paper["settling_time_ratio"], paper["peak_voltage_ratio"]
    t_text = "a settling time beyond the record" if t_ratio is None else f"{t_ratio:.3g} x its settling time"
    v_text = "no stable design" if v_ratio is None else f"{v_ratio:.3g} x its peak voltage"
    verdict = "reproduced" if paper["reproduced"] else "NOT reproduced"
    print(f"The paper's {paper['settling_time_s']:g} s / {paper['peak_voltage_V']:g} V are {verdict} "
          f"(criterion: {paper['criterion']}): this design gives {t_text} and {v_text}, with kappa = "
          f"{d['actuator_moment_per_volt_Nm_per_V']:.3e} N m/V; the sweeps show what it takes.")
    for title, rows, key in (("actuator scale (r fixed)", study.sweep_actuator, "actuator_scale"),
                             ("r (actuator scale fixed)", study.sweep_r, "r")):
        if not rows:
            continue
        print(f"\nsweep over {title}")
        print(f"{key:>14} {'kappa [N m/V]':>13} {'stable':>6} {'energy':>10} {'envelope':>10} {'peak V':>10}")
        for p in rows:
            print(f"{getattr(p, key):>14.3g} {p.moment_per_volt_Nm_per_V:>13.3e} {str(p.stable):>6} "
                  f"{_fmt_s(p.settling_time_energy_s, rec):>10} {_fmt_s(p.settling_time_envelope_s, rec):>10} "
                  f"{_fmt_v(p.peak_voltage_V):>10}")
    lqg = d["lqg"]
    conv = lqg["estimate_within_1pct_after_s"]
    print(f"\nLQG from the vibrometer at x = {c.sensor_x_m:g} m: estimate error < 1 % of the modal energy "
          f"after {_fmt_s(conv, lqg['record_s'])}, final ratio {lqg['final_error_to_modal_energy']:.2e}, "
          f"peak {lqg['peak_voltage_V']:.4g} V")
    print(f"\nsensor ranking of the 20 scan points x_k = L k/21 (k = 1 .. 20) by the observability Gramian of modes "
          f"1-{study.ranking.n_modes} (score: worst-case output energy per joule)")
    print(f"{'rank':>4} {'point':>5} {'x [mm]':>7} {'score [m^2/(s J)]':>18}")
    for row in d["sensor_ranking"]:
        print(f"{row['rank']:>4} {row['point']:>5} {1e3 * row['x_m']:>7.1f} "
              f"{row['score_m2_per_s_J']:>18.4g}")


def _stand_chain(args):
    """The stand's chain of ``--loop-rate`` (checked before any computing), or None."""
    if args.loop_rate is None:
        return None
    from labstand.control.chain import SignalChain
    from labstand.errors import ConfigError
    from labstand.signals.analog import LowPassSpec

    if args.anti_alias < 0:
        raise ConfigError("anti-alias cutoff must be >= 0 (0: no filter)", key="--anti-alias", value=args.anti_alias)
    low_pass = LowPassSpec(cutoff_Hz=args.anti_alias) if args.anti_alias else None
    return SignalChain(fs_Hz=args.loop_rate, low_pass=low_pass, delay_samples=args.delay_samples)


def _stand_design(args, config: StudyConfig, chain):
    """The controller at the DAQ rate with the stand's chain, checked on the full model."""
    from labstand.control.discrete import LqgSpec, design_for_stand

    spec = LqgSpec(weights=config.weights, n_modes=args.stand_modes, sensor_x_m=config.sensor_x_m,
                   process_noise=config.process_noise, measurement_noise=config.measurement_noise)
    return design_for_stand(config.model(), chain, spec)


def _print_stand(stand) -> None:
    print(f"\nthe controller on the stand ({stand.chain.describe()}):")
    print(stand.verdict)
    print(f"{'design tried':<62} {'stable':>6} {'radius':>9}  closed-loop damping of the design modes")
    for c in stand.candidates:
        zetas = ", ".join(f"{100 * m.closed_damping_ratio:.2f} %" for m in c.check.modes if m.modelled)
        print(f"{c.label:<62} {str(c.check.stable):>6} {c.check.spectral_radius:>9.6f}  {zetas}")


def cmd_lqr(args) -> int:
    config = StudyConfig(weights=LqrWeights(q1=args.q1, q2=args.q2, r=args.r), n_modes=args.modes,
                         sensor_x_m=args.sensor_x, actuator_scale=args.actuator_scale,
                         tension_N=args.tension, n_elements=args.elements, t_end_s=args.record,
                         process_noise=args.process_noise, measurement_noise=args.measurement_noise,
                         rank_modes=args.rank_modes)
    chain = _stand_chain(args)
    rng = None if args.seed is None else np.random.default_rng(args.seed)
    sweeps = {} if not args.no_sweeps else {"actuator_scales": (), "r_values": ()}
    study = run_study(config, rng=rng, **sweeps)
    stand = None if chain is None else _stand_design(args, config, chain)
    if args.json:
        document = study.as_dict()
        document["stand"] = None if stand is None else stand.as_dict()
        emit_json(args, document)
    else:
        _print_table(study)
        if stand is not None:
            _print_stand(stand)
    return 0


def register(subparsers) -> None:
    p = add_command(subparsers, "lqr", help="LQR design for the bimorph, closed-loop simulation, LQG, sensors")
    p.add_argument("--q1", type=finite_float, default=PAPER_Q1, help="strain-energy weight (paper: 100)")
    p.add_argument("--q2", type=finite_float, default=PAPER_Q2, help="kinetic-energy weight (paper: 1)")
    p.add_argument("--r", type=finite_float, default=PAPER_R, help="voltage weight [1/V^2] (paper: 0.01)")
    p.add_argument("--modes", type=positive_int, default=DEFAULT_DESIGN_MODES,
                   help=f"modes in the design model ({DEFAULT_DESIGN_MODES})")
    p.add_argument("--sensor-x", type=finite_float, default=0.084, help="vibrometer point for LQG [m] (0.084)")
    p.add_argument("--actuator-scale", type=finite_float, default=1.0,
                   help="factor on Table 1's moment per volt kappa = 3.04e-8 N m/V (1)")
    p.add_argument("--tension", type=finite_float, default=10.5, help="tension [N] (10.5)")
    p.add_argument("--elements", type=positive_int, default=64,
                   help="elements of the full model the design is checked and simulated on (64)")
    p.add_argument("--record", type=finite_float, default=6.0, help="simulated record length [s] (6)")
    p.add_argument("--process-noise", type=finite_float, default=DEFAULT_PROCESS_NOISE,
                   help=f"modal force noise intensity W [kg m^2/s^3] ({DEFAULT_PROCESS_NOISE:g})")
    p.add_argument("--measurement-noise", type=finite_float, default=DEFAULT_MEASUREMENT_NOISE,
                   help=f"velocity noise intensity V [(m/s)^2/Hz] ({DEFAULT_MEASUREMENT_NOISE:g})")
    p.add_argument("--rank-modes", type=positive_int, default=DEFAULT_RANK_MODES,
                   help=f"modes ranked for sensor placement ({DEFAULT_RANK_MODES})")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the LQG measurement noise (default: noise-free run)")
    p.add_argument("--no-sweeps", action="store_true",
                   help="skip the actuator-scale and r sweeps (faster)")
    p.add_argument("--loop-rate", type=finite_float, default=None, metavar="HZ",
                   help="also design the LQG at this DAQ rate with the stand's chain and check it on the full model: "
                        "verdict on today's design, best stable alternative")
    p.add_argument("--stand-modes", type=positive_int, default=3, help="design modes of the stand's controller (3)")
    p.add_argument("--anti-alias", type=finite_float, default=350.0, metavar="HZ",
                   help="the anti-alias low-pass cutoff of the stand's chain (350; 0: none)")
    p.add_argument("--delay-samples", type=int, choices=(0, 1), default=1,
                   help="computation delay of the stand's loop (1 sample)")
    p.set_defaults(func=cmd_lqr)
