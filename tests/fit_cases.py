"""Simulated lab days with a hidden truth, for the model-updating acceptance test and bench.

A :class:`SimCase` is a true strip (tension through the load cell's offset, patch edge, Kelvin-Voigt
factor, actuator), a tension history (creep, a grip slip at a move, for good or for a while) and
scripted instrument faults. :func:`run_case` writes the rig file (``sessions/rigs/sim.toml`` with
the case's ``[<role>.world]`` and ``[<role>.faults]`` keys), runs the session on the simulated rig
(resuming after a scripted timeout, as an operator would) and records, burst by burst, the tension
the simulated strip truly had: the truth a fit is judged against, whatever the simulation does
inside (issue 14 changes how the world runs; the truth comes from the world itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np

from labstand.errors import InstrumentError
from labstand.scan import load_session, run_session

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"
NOMINAL_STRIP_KV_PA_S, NOMINAL_PATCH_KV_PA_S = 4.0e3, 3.0e5  # StripDesign's defaults: the fit's start


@dataclass(frozen=True)
class SimCase:
    """One simulated session and its truth (see the module docstring)."""

    name: str
    seed: int
    nominal_N: float = 10.5
    loadcell_offset_N: float = 0.0
    edge_m: float = 0.016
    kv_factor: float = 1.0
    actuator: float = 1.0
    creep_N: float = 0.0
    creep_time_constant_s: float = 900.0
    jump_N: float = 0.0
    jump_at_move: int | None = None
    jump_duration_s: float | None = None
    faults: dict[str, dict[str, Any]] = field(default_factory=dict)
    dropout_rate_per_s: float = 0.002
    points: int = 20
    averages: int = 6
    record_s: float = 4.0
    oversample: int | None = None
    n_modes: int | None = None
    n_elements: int | None = None

    def world(self) -> dict[str, Any]:
        out: dict[str, Any] = {"seed": self.seed, "leading_edge_m": self.edge_m,
                               "strip_kv_damping_Pa_s": self.kv_factor * NOMINAL_STRIP_KV_PA_S,
                               "patch_kv_damping_Pa_s": self.kv_factor * NOMINAL_PATCH_KV_PA_S,
                               "actuator_scale": self.actuator, "creep_N": self.creep_N,
                               "creep_time_constant_s": self.creep_time_constant_s}
        if self.oversample is not None:
            out["oversample"] = self.oversample
        if self.n_modes is not None:
            out["n_modes"] = self.n_modes
        if self.n_elements is not None:
            out["n_elements"] = self.n_elements
        if self.jump_N:
            out.update(tension_jump_N=self.jump_N, tension_jump_at_move=self.jump_at_move)
            if self.jump_duration_s is not None:
                out["tension_jump_duration_s"] = self.jump_duration_s
        return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else str(value)


def dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """TOML text of nested tables of scalars and lists (what rig and session files hold)."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and scalars else []) + scalars
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(dump_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


def case_rig(case: SimCase) -> dict[str, Any]:
    rig = tomllib.loads(SIM_RIG.read_text())
    rig["load_cell"]["offset_N"] = case.loadcell_offset_N
    rig["vibrometer"]["dropout_rate_per_s"] = case.dropout_rate_per_s
    rig["daq"]["world"].update(case.world())
    for role, keys in case.faults.items():
        rig[role].setdefault("faults", {}).update(keys)
    return rig


def case_session(case: SimCase, rig_path: Path) -> str:
    return dump_toml({
        "session": {"name": case.name, "rig": rig_path.as_posix(), "seed": case.seed},
        "points": {"count": case.points},
        "tension": {"nominal_N": case.nominal_N, "tolerance_N": 0.4, "settle_s": 1.0},
        "acquisition": {"fs_Hz": 2048.0, "record_s": case.record_s, "averages": case.averages},
        "quality": {"band_Hz": [50.0, 320.0], "min_coherence": 0.7, "coherence_quantile": 0.2, "max_retries": 2},
    })


@dataclass(frozen=True)
class CaseRun:
    """A run case: its archive and the truth, per burst and per point."""

    case: SimCase
    archive: Path
    bursts: list[dict[str, float]]
    faults: list[dict[str, Any]]
    resumed: int

    def point_truth_N(self, x_m: float, n_last: int) -> float:
        """Mean true tension over the last ``n_last`` bursts at spot ``x_m`` (the point's selected attempt)."""
        at = [b["tension_N"] for b in self.bursts if abs(b["x_m"] - x_m) < 1e-6]
        return float(np.mean(at[-n_last:])) if at else math.nan

    def block_truth_N(self, x_m) -> float:
        """Mean true tension of the points at ``x_m`` (what the fitted block tension stands for)."""
        return float(np.mean([self.point_truth_N(float(x), self.case.averages) for x in x_m]))


def _probing_factory(bursts: list[dict[str, float]], faults: list[dict[str, Any]]):
    """The sim backend, with every world's bursts and faults recorded (one world per opened rig)."""
    from labstand.sim.backends import SHARED_KEY
    from labstand.sim.backends import factory as sim_factory

    def factory(role: str, config: Any, context: Any) -> Any:
        instrument = sim_factory(role, config, context)
        world = context.shared[SHARED_KEY]
        if not getattr(world, "_truth_probe", False):
            acquire = world.acquire

            def probed(n_samples: int, fs_Hz: float):
                record = acquire(n_samples, fs_Hz)
                # the tension of the model the burst was simulated with: the truth, to the simulation
                bursts.append({"x_m": float(world.laser_x_m), "tension_N": float(world.model_tension_N),
                               "t_s": float(world.last_burst["t_start_s"])})
                return record

            world.acquire = probed
            world._truth_probe = True
            world.fault_log = _Recorder(world.fault_log, faults)
        return instrument

    factory.schema = sim_factory.schema  # type: ignore[attr-defined]
    factory.is_labstand_sim = True  # type: ignore[attr-defined]
    return factory


class _Recorder(list):
    """The world's fault log, also copied to a list that outlives the world."""

    def __init__(self, items, sink: list) -> None:
        super().__init__(items)
        self.sink = sink

    def append(self, event) -> None:  # type: ignore[override]
        super().append(event)
        self.sink.append(event.as_dict())


def run_case(case: SimCase, directory: Path, *, max_resumes: int = 3) -> CaseRun:
    """Run the case's session into ``directory / 'archive'`` and return it with its truth."""
    directory.mkdir(parents=True, exist_ok=True)
    rig_path = directory / "rig.toml"
    rig_path.write_text(dump_toml(case_rig(case)))
    session_path = directory / "session.toml"
    session_path.write_text(case_session(case, rig_path))
    bursts: list[dict[str, float]] = []
    faults: list[dict[str, Any]] = []
    backends = {"sim": _probing_factory(bursts, faults)}
    out = directory / "archive"
    resumed = 0
    try:
        run_session(load_session(session_path), out=out, progress=False, backends=backends)
    except InstrumentError:
        while resumed < max_resumes:
            resumed += 1
            try:
                run_session(resume=out, progress=False, backends=backends)
                break
            except InstrumentError:
                continue
    return CaseRun(case=case, archive=out, bursts=bursts, faults=faults, resumed=resumed)


#: The cases of bench/bench_fit_acceptance.py: several seeds and truths, each a day in the lab.
CASES: tuple[SimCase, ...] = (
    SimCase("creep", seed=11, nominal_N=9.6, loadcell_offset_N=0.2, edge_m=0.018, kv_factor=2.0, actuator=1.0,
            creep_N=0.11, creep_time_constant_s=600.0),
    SimCase("slip for good", seed=12, nominal_N=10.5, loadcell_offset_N=-0.1, edge_m=0.0165, kv_factor=1.25,
            actuator=1.1, creep_N=0.05, jump_N=-0.25, jump_at_move=11),
    SimCase("slip and re-seat", seed=13, nominal_N=12.0, edge_m=0.015, kv_factor=0.8, actuator=0.9, creep_N=0.08,
            jump_N=-0.25, jump_at_move=15, jump_duration_s=25.0),
    SimCase("faults", seed=14, nominal_N=8.8, loadcell_offset_N=0.1, edge_m=0.017, kv_factor=1.5, actuator=1.2,
            creep_N=0.1, faults={"vibrometer": {"overrange_at_move": 7, "dropout_at_burst": 40}}),
    SimCase("timeout and resume", seed=15, nominal_N=10.5, edge_m=0.016, kv_factor=1.0, actuator=1.0,
            creep_N=0.15, creep_time_constant_s=400.0, jump_N=0.2, jump_at_move=5,
            faults={"daq": {"timeout_at_call": 90}}, dropout_rate_per_s=0.01),
    SimCase("low tension", seed=16, nominal_N=6.9, loadcell_offset_N=-0.15, edge_m=0.0185, kv_factor=1.8,
            actuator=1.05, creep_N=0.06, faults={"vibrometer": {"overrange_at_move": 12}}),
)
