"""The scan orchestrator: plan of points, per-point measure -> H1 -> quality gate -> archive.

Public API (also what session files build)::

    from labstand.scan import ScanPlan, AcquisitionSettings, QualityGate, load_session, run_session
    session = load_session("sessions/dry_run.toml")
    print(session.plan.describe())
    result = run_session(session, out="runs/dry")       # RunResult: archive, simulated, status, points
    run_session(session, on_point=lambda doc: print(doc["point_number"], doc["status"]))  # labstand.scan.hooks

A session file with a ``[control]`` table (:class:`ControlPlan`) is a closed-loop session instead: the
stand's controller designed per block (labstand.control) and its ring-downs and FRFs run on the DAQ's loop
(:mod:`labstand.scan.closed_loop`); ``RunResult.control`` summarises it.

Imports labstand.hal / rig / signals / archive / control / model: never drivers or sim_backends.
"""

from labstand.scan.capabilities import (InitialCondition, Reseedable, SettleClock, TensionActuator, WallClock,
                                        find_capability)
from labstand.scan.closed_loop import ControlLoopStopped
from labstand.scan.control_plan import ControlPlan, FrfTests, LoopTest, RingDownTests
from labstand.scan.hooks import HOOKS, RunControl, Subscribers
from labstand.scan.measure import auto_range, fire_burst, gate, measure_attempt, measure_point
from labstand.scan.plan import (PAPER_TENSIONS_N, STRIP_LENGTH_M, AcquisitionSettings, PlanCheck, QualityGate,
                                ScanPlan, equally_spaced_points)
from labstand.scan.progress import Progress
from labstand.scan.runner import PointSummary, RunResult, archive_points, default_archive_dir, run_session
from labstand.scan.session import (Session, load_session, make_session, plan_tables, session_from_archive_config,
                                   session_from_mapping)
from labstand.scan.tension import TensionNotSetError, TensionSet, TensionSetter
from labstand.signals.chirp import ChirpSpec

__all__ = [
    "ControlLoopStopped", "ControlPlan", "FrfTests", "InitialCondition", "LoopTest", "RingDownTests",
    "AcquisitionSettings", "ChirpSpec", "HOOKS", "PAPER_TENSIONS_N", "PlanCheck", "PointSummary", "Progress", "QualityGate",
    "Reseedable", "RunControl", "RunResult", "STRIP_LENGTH_M", "ScanPlan", "Session", "SettleClock", "Subscribers", "TensionActuator",
    "TensionNotSetError", "TensionSet", "TensionSetter", "WallClock", "archive_points", "auto_range",
    "default_archive_dir", "equally_spaced_points", "find_capability", "fire_burst", "gate", "load_session",
    "make_session", "measure_attempt", "measure_point", "plan_tables", "run_session", "session_from_archive_config", "session_from_mapping",
]
