"""The orchestrator on small in-test fakes of every hal role: plan checks, the per-point state machine
(retry, failure, auto-range), tension setting, 0 V on every exit path, and resume."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import scipy.signal

from labstand.archive import SessionArchive
from labstand.errors import ConfigError, InstrumentTimeout, SafetyLimitError, TransportError
from labstand.hal import BurstRecord, Channel, InstrumentBase, MonitorCheck, VoltageBudget
from labstand.rig import Rig, TableSchema
from labstand.scan.interrupt import StopRequested
from labstand.scan import (AcquisitionSettings, ChirpSpec, Progress, QualityGate, ScanPlan, TensionNotSetError,
                           equally_spaced_points, load_session, run_session)

FS_HZ = 1024.0
F_N_HZ, ZETA = 73.0, 0.02
RANGES = (0.001, 0.005, 0.025, 0.125)  # m/s per V


class World:
    """The fake physics shared by the fake roles: one resonance, a virtual clock, scriptable faults."""

    def __init__(self) -> None:
        self.t_s = 0.0
        self.tension_N = 10.5
        self.drift_per_burst_N = 0.0
        self.x_m = 0.0
        self.range_m_s_per_V = 0.001          # the clean signal uses about a third of the input range
        self.gain_m_s_per_V = 0.02            # velocity per amplifier-input volt at the resonance
        self.noise_m_s = 1e-7
        self.noisy_bursts: set[int] = set()   # burst numbers (1-based) with noise that ruins coherence
        self.overrange_bursts: set[int] = set()
        self.faults: dict[int, BaseException] = {}
        self.monitor_gain_error = 0.0
        self.bursts = 0
        self.ao_level_V = 0.0
        self.max_ao_V = 0.0
        self.loaded: np.ndarray | None = None
        self.armed = False
        self.moves: list[float] = []
        self.homed = 0
        self.safe_calls = 0
        self.rng = np.random.default_rng(0)
        wn = 2 * np.pi * F_N_HZ
        # velocity per amplifier-input volt of one mode, discretised once (bilinear)
        self.b, self.a = scipy.signal.bilinear([2 * ZETA * wn, 0.0], [1.0, 2 * ZETA * wn, wn ** 2],
                                               FS_HZ)

    # capabilities the orchestrator looks for
    def sleep(self, seconds: float) -> None:
        self.t_s += seconds

    def now_s(self) -> float:
        return self.t_s

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def true_frf(self, f_Hz: np.ndarray) -> np.ndarray:
        _, h = scipy.signal.freqz(self.b, self.a, worN=f_Hz, fs=FS_HZ)
        return self.gain_m_s_per_V * h

    def burst(self, n: int, fs: float) -> BurstRecord:
        self.bursts += 1
        k = self.bursts
        if k in self.faults:
            raise self.faults[k]
        u = self.loaded if (self.armed and self.loaded is not None) else np.zeros(n)
        self.max_ao_V = max(self.max_ao_V, float(np.max(np.abs(u))))
        v = self.gain_m_s_per_V * scipy.signal.lfilter(self.b, self.a, u)
        noise = (1e-2 if k in self.noisy_bursts else self.noise_m_s) * self.rng.standard_normal(n)
        volts = (v + noise) / self.range_m_s_per_V
        self.overrange_now = bool(np.max(np.abs(volts)) > 10.0) or k in self.overrange_bursts
        clipped_v = np.clip(volts, -10.0, 10.0)
        monitor = u * 50.0 * 0.01 * (1.0 + self.monitor_gain_error)
        self.t_s += n / fs
        self.tension_N += self.drift_per_burst_N
        self.ao_level_V = 0.0
        return BurstRecord(fs_Hz=fs, t_start_s=self.t_s, channels=(
            Channel("drive_monitor", "V", (-1.0, 1.0), monitor, bool(np.max(np.abs(monitor)) >= 0.999)),
            Channel("velocity", "V", (-10.0, 10.0), clipped_v, bool(np.max(np.abs(volts)) >= 9.99))))


class _Fake(InstrumentBase):
    def __init__(self, world: World, role: str) -> None:
        self.world, self.role = world, role

    def identify(self) -> str:
        return f"fake {self.role}"

    def read_state(self) -> dict[str, Any]:
        return {}

    def safe_state(self) -> None:
        self.world.safe_calls += 1
        if self.role in ("chirp_source", "daq"):
            self.world.ao_level_V = 0.0
            self.world.armed = False

    def close(self) -> None:
        pass


class FakeSource(_Fake):
    max_amplitude_V = 5.0

    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        self.world.loaded = np.asarray(samples_V, dtype=float).copy()

    def arm(self) -> None:
        self.world.armed = True

    def fire(self) -> None:
        assert self.world.armed

    def wait_done(self, timeout_s: float) -> None:
        pass


class FakeAmp(_Fake):
    budget = VoltageBudget(gain=50.0, amplifier_output_limit_V=750.0, rated_voltage_V=60.0, input_limit_V=15.0,
                           capacitance_F=100e-9, current_limit_A=0.05)
    gain = 50.0
    monitor_ratio = 0.01

    def check_waveform(self, samples_V: np.ndarray, fs_Hz: float):
        return self.budget.check(samples_V, fs_Hz)

    def check_monitor(self, input_V: np.ndarray, monitor_V: np.ndarray) -> MonitorCheck:
        expected = 50.0 * np.asarray(input_V)
        measured = np.asarray(monitor_V) / 0.01
        rel = float(np.sqrt(np.mean((measured - expected) ** 2)) / np.sqrt(np.mean(expected ** 2)))
        return MonitorCheck(ok=rel <= 0.05, rel_error=rel, gain_estimate=50.0 * (1 + rel), tolerance=0.05)


class FakeVib(_Fake):
    def available_ranges(self) -> tuple[float, ...]:
        return RANGES

    def get_range(self) -> float:
        return self.world.range_m_s_per_V

    def set_range(self, s: float) -> float:
        self.world.range_m_s_per_V = s
        return s

    def overrange(self) -> bool:
        return bool(getattr(self.world, "overrange_now", False))

    def signal_level(self) -> float | None:
        return None


class FakeLoadCell(_Fake):
    def read_tension_N(self) -> float:
        return self.world.tension_N

    def tare(self) -> None:
        pass


class FakeStage(_Fake):
    limits_m = (0.004, 0.214)

    def home(self) -> None:
        self.world.homed += 1

    def move_to(self, x_m: float) -> None:
        if not self.limits_m[0] <= x_m <= self.limits_m[1]:
            raise SafetyLimitError(f"{x_m} outside")
        self.world.moves.append(x_m)
        self.world.x_m = x_m

    def position_m(self) -> float:
        return self.world.x_m

    def is_busy(self) -> bool:
        return False

    def stop(self) -> None:
        pass


class FakeDaq(_Fake):
    def channel_names(self) -> tuple[str, ...]:
        return ("drive_monitor", "velocity")

    def acquire(self, n_samples: int, fs_Hz: float, *, fire: Callable[[], None] | None = None,
                timeout_s: float = 10.0) -> BurstRecord:
        if fire is not None:
            fire()
        self.world.ao_level_V = float(np.max(np.abs(self.world.loaded))) if self.world.armed else 0.0
        return self.world.burst(n_samples, fs_Hz)


class Actuator:
    def __init__(self, world: World) -> None:
        self.world = world
        self.calls: list[float] = []

    def set_tension_N(self, tension_N: float) -> None:
        self.calls.append(tension_N)
        self.world.tension_N = tension_N


ROLE_CLASSES = {"chirp_source": FakeSource, "amplifier": FakeAmp, "vibrometer": FakeVib, "load_cell": FakeLoadCell,
                "scan_stage": FakeStage, "daq": FakeDaq}


class Bench:
    """Builds the fake backends; the world is shared through BackendContext.shared like a real sim."""

    def __init__(self, *, actuator: bool = True) -> None:
        self.world = World()
        self.actuator = Actuator(self.world) if actuator else None

    def backends(self) -> dict[str, Any]:
        def factory(role: str, config: Any, context: Any) -> Any:
            context.shared["fake-world"] = self.world
            if self.actuator is not None:
                context.shared["fake-actuator"] = self.actuator
            return ROLE_CLASSES[role](self.world, role)

        factory.schema = {role: TableSchema({}) for role in ROLE_CLASSES}  # type: ignore[attr-defined]
        return {"fake": factory}


RIG_TOML = "[bimorph]\nrated_voltage_V = 60.0\ncapacitance_F = 100e-9\n\n" + "\n".join(
    f'[{role}]\nbackend = "fake"\n' for role in ROLE_CLASSES)


def write_session(tmp_path: Path, body: str = "", *, name: str = "s.toml") -> Path:
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    text = ('[session]\nrig = "rig.toml"\nseed = 7\n'
            '[points]\nx_m = [0.03, 0.08, 0.13]\n'
            '[acquisition]\nfs_Hz = 1024.0\nrecord_s = 1.0\naverages = 3\nsettle_s = 0.1\n'
            '[tension]\nnominal_N = 10.5\nsettle_s = 1.0\n' + body)
    path = tmp_path / name
    path.write_text(text)
    return path


def small_session(tmp_path: Path, body: str = ""):
    return load_session(write_session(tmp_path, body))


def run(tmp_path: Path, bench: Bench, session=None, **kw):
    session = session or small_session(tmp_path)
    kw.setdefault("out", tmp_path / "arch")
    return run_session(session, backends=bench.backends(), progress=False, **kw)


# ---------------------------------------------------------------------------------------------- plan

def test_default_plan_is_the_papers_scan():
    plan = ScanPlan()
    assert plan.n_points == 20
    assert plan.x_m == pytest.approx([0.218 * (i + 1) / 21 for i in range(20)])
    assert plan.acquisition.n_samples == 8192 and plan.acquisition.df_Hz == 0.25
    assert plan.acquisition.averages == 10 and plan.quality.band_Hz == (50.0, 320.0)
    u = plan.drive_waveform()
    assert u[0] == 0.0 and u[-1] == 0.0 and np.max(np.abs(u)) <= 0.5
    text = plan.describe()
    assert "20 points" in text and "10.4, 20.8" in text and "0.25 Hz lines" in text and "50-320 Hz" in text
    assert json.loads(json.dumps(plan.as_dict()))["acquisition"]["fs_Hz"] == 2048.0


def test_plan_rejects_inconsistent_settings():
    with pytest.raises(ConfigError) as info:
        ScanPlan(acquisition=AcquisitionSettings(fs_Hz=600.0))
    assert info.value.key == "excitation.f_stop_Hz"
    with pytest.raises(ConfigError) as info:
        ScanPlan(quality=QualityGate(band_Hz=(5.0, 400.0)))
    assert info.value.key == "quality.band_Hz"
    with pytest.raises(ConfigError, match="differ"):
        ScanPlan(tensions_N=(10.5, 10.501))
    with pytest.raises(ConfigError):
        equally_spaced_points(0)


def test_session_file_errors_name_file_key_value_and_allowed(tmp_path):
    good = write_session(tmp_path)
    s = load_session(good)
    assert s.rig_path == (tmp_path / "rig.toml").resolve() and s.seed == 7 and s.plan.x_m == (0.03, 0.08, 0.13)
    cases = [
        ("[quality]\nmin_cohernce = 0.9\n", "quality.min_cohernce", "min_coherence"),
        ("[excitation]\namplitude_V = -1.0\n", "excitation.amplitude_V", "> 0 V"),
        ("[excitation]\nsweep = 'square'\n", "excitation.sweep", "'linear'"),
        ("[quality]\nband_Hz = [300.0, 20.0]\n", "quality.band_Hz", "low < high"),
        ("[quality]\nmax_retries = 1.5\n", "quality.max_retries", "0 .. 20"),
        ("[nonsense]\na = 1\n", "nonsense", "[session]"),
    ]
    for body, key, allowed in cases:
        path = write_session(tmp_path, body, name="bad.toml")
        with pytest.raises(ConfigError) as info:
            load_session(path)
        err = info.value
        assert err.file == str(path) and err.key == key, (body, str(err))
        assert allowed in (err.allowed or ""), (body, str(err))
        assert str(path) in str(err) and key in str(err)
    path = tmp_path / "norig.toml"
    path.write_text('[session]\nrig = "missing.toml"\n')
    with pytest.raises(ConfigError, match="rig file not found") as info:
        load_session(path)
    assert info.value.key == "session.rig"
    path.write_text('[session]\nrig = "rig.toml"\n[points]\ncount = 5\nx_m = [0.1]\n')
    with pytest.raises(ConfigError, match="either x_m or count"):
        load_session(path)
    path.write_text('[session]\nrig = "rig.toml"\n[tension]\ntolerance_N = -1.0\n')
    with pytest.raises(ConfigError) as info:
        load_session(path)
    assert info.value.key == "tension.tolerance_N"


def test_check_refuses_before_anything_moves(tmp_path):
    bench = Bench()
    outside = small_session(tmp_path)
    with Rig.open(outside.rig_path, backends=bench.backends()) as rig:
        check = outside.plan.check(rig)
        assert check.budget.peak_output_V == pytest.approx(25.0, rel=1e-3)
        with pytest.raises(SafetyLimitError, match="stage limits"):
            replace(outside.plan, x_m=(0.05, 0.215)).check(rig)
        with pytest.raises(SafetyLimitError, match="bimorph rated voltage"):
            replace(outside.plan, excitation=ChirpSpec(amplitude_V=2.0)).check(rig)
        with pytest.raises(SafetyLimitError, match="chirp source's limit 5 V"):
            replace(outside.plan, excitation=ChirpSpec(amplitude_V=6.0)).check(rig)
    assert bench.world.moves == [] and bench.world.bursts == 0 and bench.world.loaded is None
    hot = load_session(write_session(tmp_path, "[excitation]\namplitude_V = 2.0\n", name="hot.toml"))
    with pytest.raises(SafetyLimitError):
        run(tmp_path, bench, hot)
    assert not (tmp_path / "arch").exists() and bench.world.bursts == 0


# ------------------------------------------------------------------------------------- state machine

def test_clean_scan_measures_h1_from_the_monitor(tmp_path):
    bench = Bench()
    bench.world.tension_N = 9.0  # the actuator must set it
    result = run(tmp_path, bench)
    assert result.status == "complete" and result.measured == 3 and not result.simulated
    assert [p.status for p in result.points] == ["ok"] * 3
    assert bench.actuator.calls == [10.5] and bench.world.homed == 1
    assert bench.world.moves == [0.03, 0.08, 0.13]
    assert bench.world.ao_level_V == 0.0 and bench.world.safe_calls >= 6
    archive = SessionArchive.open(result.archive)
    assert archive.status == "complete" and archive.metadata.seed == 7
    point = archive.point("T10p50N", 1)
    frf = point.frf
    assert frf.reference == "amplifier_input_V"  # the monitor converted to amplifier-input volts
    sel = (frf.f_Hz >= 5) & (frf.f_Hz <= 320)
    true = bench.world.true_frf(frf.f_Hz[sel])
    assert np.allclose(frf.H1[sel], true, rtol=2e-3, atol=1e-4 * np.max(np.abs(true)))
    assert point.min_coherence > 0.999
    bursts = point.selected.bursts
    assert bursts.n_bursts == 3 and bursts.n_samples == 1024
    # one ranging burst per point on top of the averages
    assert bench.world.bursts == 3 * (3 + 1)
    kinds = [e["kind"] for e in archive.events()]
    assert kinds[:2] == ["session_start", "block_start"] and kinds[-1] == "session_end"


def test_low_coherence_is_remeasured_then_ok(tmp_path):
    bench = Bench()
    # point 0: ranging burst 1, bursts 2-4; point 1: ranging 5, attempt 1 = 6-8 (burst 7 noisy), then 9 ranging, 10-12
    bench.world.noisy_bursts = {7}
    result = run(tmp_path, bench)
    statuses = [(p.status, p.retries) for p in result.points]
    assert statuses == [("ok", 0), ("retried", 1), ("ok", 0)]
    rec = SessionArchive.open(result.archive).point("T10p50N", 1)
    assert not rec.attempts[0].passed and "coherence below 0.7" in rec.attempts[0].reason
    assert rec.attempts[1].passed and rec.selected_attempt == 1 and "first rejection" in rec.reason


def test_point_fails_with_the_reason_after_k_retries(tmp_path):
    bench = Bench()
    # point 0 has K+1 = 3 attempts, each 1 ranging + 3 bursts: noise in one burst of each
    bench.world.noisy_bursts = {3, 7, 11}
    result = run(tmp_path, bench)
    first = result.points[0]
    assert first.status == "failed" and first.retries == 2
    assert "3 attempt(s) rejected" in first.reason and "coherence below 0.7" in first.reason
    assert [p.status for p in result.points[1:]] == ["ok", "ok"]
    rec = SessionArchive.open(result.archive).point("T10p50N", 0)
    assert len(rec.attempts) == 3 and not any(a.passed for a in rec.attempts) and rec.frf is not None


def test_overrange_moves_the_vibrometer_to_a_coarser_range(tmp_path):
    bench = Bench()
    bench.world.gain_m_s_per_V = 0.1  # 16 V at the finest range: over-range
    result = run(tmp_path, bench)
    assert [p.status for p in result.points] == ["ok"] * 3
    rec = SessionArchive.open(result.archive).point("T10p50N", 0)
    used = rec.selected.vibrometer_range_m_s_per_V
    assert used == RANGES[1] and rec.selected.quality["ranging_bursts"] == 2
    # the velocity is in m/s whatever the range: H1 still matches the truth at the peak
    i = int(np.argmin(np.abs(rec.frf.f_Hz - F_N_HZ)))
    assert abs(rec.frf.H1[i]) == pytest.approx(abs(bench.world.true_frf(rec.frf.f_Hz[i:i + 1])[0]), rel=5e-3)


def test_a_weak_signal_moves_the_vibrometer_finer_once(tmp_path):
    bench = Bench()
    bench.world.range_m_s_per_V = RANGES[-1]  # the clean signal uses 0.3 % of the input at the coarsest range
    result = run(tmp_path, bench)
    assert [p.status for p in result.points] == ["ok"] * 3
    rec = SessionArchive.open(result.archive).point("T10p50N", 0)
    # straight to the finest range that keeps the signal under half the input, in one step
    assert rec.selected.vibrometer_range_m_s_per_V == RANGES[0] and rec.selected.quality["ranging_bursts"] == 2


def test_gate_on_the_minimum_names_the_worst_line(tmp_path):
    bench = Bench()
    bench.world.noisy_bursts = {3}
    result = run(tmp_path, bench, small_session(tmp_path, "[quality]\ncoherence_quantile = 0.0\n"))
    assert result.points[0].status == "retried"
    reason = SessionArchive.open(result.archive).point("T10p50N", 0).attempts[0].reason
    assert reason.startswith("min coherence ") and " < 0.7 in 50-320 Hz at " in reason


def test_overrange_during_the_bursts_fails_the_gate(tmp_path):
    bench = Bench()
    bench.world.overrange_bursts = {3}
    result = run(tmp_path, bench)
    assert result.points[0].status == "retried"
    rec = SessionArchive.open(result.archive).point("T10p50N", 0)
    assert "over-range in 1 of 3 bursts" in rec.attempts[0].reason
    assert rec.attempts[0].bursts.overrange == (False, True, False)


def test_tension_drift_and_monitor_disagreement_are_rejected(tmp_path):
    bench = Bench()
    bench.world.drift_per_burst_N = 0.1
    bench.world.monitor_gain_error = 0.2
    result = run(tmp_path, bench, small_session(tmp_path, "[quality]\nmax_retries = 0\n"))
    reason = result.points[0].reason
    assert result.points[0].status == "failed" and result.points[0].retries == 0
    assert "tension drift +0.300 N" in reason and "monitor disagrees" in reason
    # the drift carries the tension out of its band for the later points
    assert "outside 10.5 +/- 0.3 N" in result.points[2].reason


# ----------------------------------------------------------------------------------- tension blocks

def test_operator_is_prompted_per_block_and_non_interactive_fails_first(tmp_path):
    body = "[tension]\nnominal_N = [8.8, 12.0]\nsettle_s = 1.0\n"
    path = write_session(tmp_path, "")
    path.write_text(path.read_text().replace("[tension]\nnominal_N = 10.5\nsettle_s = 1.0\n", body))
    session = load_session(path)
    bench = Bench(actuator=False)
    with pytest.raises(TensionNotSetError, match="--yes"):
        run(tmp_path, bench, session, interactive=False)
    assert bench.world.moves == [] and bench.world.bursts == 0 and not (tmp_path / "arch").exists()

    prompts: list[str] = []

    def operator(text: str) -> str:
        prompts.append(text)
        bench.world.tension_N = 8.8 if len(prompts) == 1 else 12.0
        return ""

    result = run(tmp_path, bench, session, prompt=operator, interactive=True)
    assert result.status == "complete" and len(result.points) == 6
    assert len(prompts) == 2 and "8.8 N" in prompts[0] and "12 N" in prompts[1]
    archive = SessionArchive.open(result.archive)
    assert archive.blocks() == ("T8p80N", "T12p00N")
    starts = [e for e in archive.events() if e["kind"] == "block_start"]
    assert [e["method"] for e in starts] == ["operator", "operator"]
    assert [p.tension_N for p in result.points] == pytest.approx([8.8] * 3 + [12.0] * 3)

    with pytest.raises(TensionNotSetError, match="assume-tension"):
        run(tmp_path, Bench(actuator=False), session, out=tmp_path / "b", assume_tension=True)


# --------------------------------------------------------------------------- exits, 0 V and resume

@pytest.mark.parametrize("fault, cause", [
    (InstrumentTimeout("daq did not finish", instrument="daq"), "fault"),
    (TransportError("[Errno 5] Input/output error", role="daq", port="Dev1", operation="burst"), "fault"),
    (KeyboardInterrupt(), "ctrl-c"),
    (StopRequested("SIGTERM", "SIGTERM"), "sigterm"),
    (StopRequested("SIGHUP", "SIGHUP"), "sighup"),
    (RuntimeError("bug"), "error"),
])
def test_every_exit_path_leaves_0V_and_resume_finishes(tmp_path, fault, cause):
    bench = Bench()
    bench.world.faults = {6: fault}  # inside point 1's first attempt
    with pytest.raises(type(fault)):
        run(tmp_path, bench)
    assert bench.world.ao_level_V == 0.0 and not bench.world.armed
    archive = SessionArchive.open(tmp_path / "arch")
    assert archive.completed_points("T10p50N") == {0} and archive.status == "interrupted"
    stop = [e for e in archive.events() if e["kind"] == "interruption"][-1]
    assert stop["cause"] == cause and stop["error"] == type(fault).__name__
    if isinstance(fault, TransportError):   # issue 11, finding 7: journalled with its type, role and port
        assert (stop["role"], stop["port"]) == ("daq", "Dev1") and "Input/output error" in stop["message"]

    bench2 = Bench()
    result = run_session(resume=tmp_path / "arch", backends=bench2.backends(), progress=False)
    assert result.status == "complete" and result.measured == 2
    assert bench2.world.moves == [0.08, 0.13]   # continues with the first unfinished point
    assert bench2.world.ao_level_V == 0.0
    archive = SessionArchive.open(tmp_path / "arch")
    assert archive.status == "complete" and archive.is_complete()
    resume = [e for e in archive.events() if e["kind"] == "resume"]
    assert len(resume) == 1 and resume[0]["previous_status"] == "interrupted"
    assert isinstance(resume[0]["run_seed"], int) and resume[0]["run_seed"] != 7
    assert archive.metadata.session_config["session"]["seed"] == 7


def test_resume_of_a_complete_archive_measures_nothing(tmp_path):
    run(tmp_path, Bench())
    bench = Bench()
    result = run_session(resume=tmp_path / "arch", backends=bench.backends(), progress=False)
    assert result.status == "complete" and result.measured == 0 and len(result.points) == 3
    assert bench.world.bursts == 0 and bench.world.moves == []


def test_progress_line():
    buf = io.StringIO()
    p = Progress(4, stream=buf)
    p.point_done("T10p50N point 1 (x = 10.4 mm)", "ok", 0)
    p.point_done("T10p50N point 2 (x = 20.8 mm)", "retried", 1)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("[#####...............] 1/4 done: T10p50N point 1 (x = 10.4 mm) ok") and "ETA" in lines[0]
    assert "2/4 done" in lines[1] and "point 2 (x = 20.8 mm)" in lines[1] and "retries 1" in lines[1]


# ------------------------------------------------------------------------------- block consistency

def test_a_point_whose_tension_departs_from_the_block_is_remeasured_then_kept_and_flagged(tmp_path, monkeypatch):
    bench = Bench()
    slipped = {4: 10.25}  # the 4th point sits at a grip slip that lets go again before the 5th

    def move_to(self, x_m: float) -> None:
        self.world.moves.append(float(x_m))
        self.world.x_m = float(x_m)
        self.world.tension_N = slipped.get(len(self.world.moves), 10.5)

    monkeypatch.setattr(ROLE_CLASSES["scan_stage"], "move_to", move_to)
    body = "[points]\nx_m = [0.03, 0.06, 0.09, 0.12, 0.15, 0.18]\n"
    text = write_session(tmp_path).read_text().replace("[points]\nx_m = [0.03, 0.08, 0.13]\n", body)
    (tmp_path / "s.toml").write_text(text)
    result = run(tmp_path, bench, load_session(tmp_path / "s.toml"))
    status = [(p.status, p.retries) for p in result.points]
    assert status == [("ok", 0)] * 3 + [("retried", 2)] + [("ok", 0)] * 2
    flagged = result.points[3]
    assert flagged.reason.startswith("flagged: tension 10.250 N departs from the block's running median 10.500 N "
                                     "(last 3 points) by -0.250 N, more than 0.1 N")
    assert flagged.reason.endswith("(after 3 attempts)")
    record = SessionArchive.open(result.archive).point("T10p50N", 3)
    assert record.selected.quality["tension_consistent"] is False and record.frf is not None
    assert record.selected.quality["block_median_tension_N"] == pytest.approx(10.5)
    good = SessionArchive.open(result.archive).point("T10p50N", 4)
    assert good.selected.quality["tension_consistent"] is True


@pytest.mark.parametrize("value", ["0.0", "-0.1", "nan", "inf"])
def test_the_block_consistency_limit_cannot_be_switched_off(tmp_path, value):
    path = write_session(tmp_path, "max_departure_N = " + value + "\n")
    text = path.read_text().replace("[tension]\nnominal_N = 10.5\nsettle_s = 1.0\nmax_departure_N",
                                    "[tension]\nnominal_N = 10.5\nsettle_s = 1.0\nmax_departure_N")
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_session(path)
    assert info.value.key == "tension.max_departure_N" and "> 0 N" in info.value.allowed
    assert str(path) in str(info.value)
def test_a_doctored_archive_gets_no_more_trust_than_a_rig_file(tmp_path):
    # issue 11, finding 3: `run --resume` of a doctored archive loaded its stored visa_library unchecked
    bench = Bench()
    bench.world.faults = {4: KeyboardInterrupt()}
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path, bench)
    session_json = tmp_path / "arch" / "session.json"
    clean = session_json.read_text()
    doc = json.loads(clean)
    doc["rig_config"]["chirp_source"] = {"backend": "keysight33500b", "resource": "USB0::0x1::0x2::MY1::INSTR",
                                         "visa_library": str(tmp_path / "evil.so")}
    session_json.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"session.json.*chirp_source.visa_library.*--allow-visa-library"):
        run_session(resume=tmp_path / "arch", backends=Bench().backends(), progress=False)
    # the same for a rig file the doctored archive points to
    evil_rig = tmp_path / "evil.toml"
    evil_rig.write_text(RIG_TOML.replace('[chirp_source]\nbackend = "fake"\n', '[chirp_source]\nbackend = '
                        f'"keysight33500b"\nresource = "USB0::0x1::0x2::MY1::INSTR"\nvisa_library = '
                        f'"{tmp_path / "evil.so"}"\n'))
    doc = json.loads(clean)
    doc["session_config"]["session"]["rig"] = str(evil_rig)
    session_json.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"evil.toml.*chirp_source.visa_library"):
        run_session(resume=tmp_path / "arch", backends=Bench().backends(), progress=False)
    session_json.write_text(clean)
    assert run_session(resume=tmp_path / "arch", backends=Bench().backends(), progress=False).status == "complete"
