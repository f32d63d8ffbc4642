"""`labstand run` and `labstand reprocess` end to end on the simulated rig, including the kill -9 test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labstand.archive import SessionArchive
from labstand.cli import main
from labstand.scan import PAPER_TENSIONS_N, load_session, run_session

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"
IMPACT = ROOT.parent / "shared" / "realdata" / "impact_hammer"
needs_sim = pytest.mark.skipif(not SIM_RIG.is_file(), reason="sessions/rigs/sim.toml not present")


def small_session(tmp_path: Path, *, count: int = 4, averages: int = 3, record_s: float = 1.0,
                  extra: str = "", name: str = "small.toml") -> Path:
    """A quick session on the simulated rig: few points, few bursts, short records."""
    path = tmp_path / name
    path.write_text(f"""
[session]
name = "small"
rig = "{SIM_RIG.as_posix()}"
seed = 11
[points]
count = {count}
[tension]
nominal_N = 10.5
settle_s = 1.0
[acquisition]
fs_Hz = 2048.0
record_s = {record_s}
averages = {averages}
[quality]
band_Hz = [50.0, 320.0]
min_coherence = 0.5
coherence_quantile = 0.2
max_retries = 1
check_monitor = true
{extra}""")
    return path


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "labstand.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


@needs_sim
def test_run_json_on_the_simulated_rig(tmp_path, capsys):
    session = small_session(tmp_path)
    out = tmp_path / "arch"
    assert main(["run", str(session), "--out", str(out), "--json", "--no-report"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["archive"] == str(out) and doc["simulated"] is True and doc["status"] == "complete"
    assert len(doc["points"]) == 4
    for p, x in zip(doc["points"], load_session(session).plan.x_m):
        assert set(p) >= {"x_m", "status", "min_coherence", "retries", "tension_N"}
        assert p["x_m"] == pytest.approx(x) and p["status"] in ("ok", "retried", "failed")
        assert 10.0 < p["tension_N"] < 10.6   # the simulated strip's true tension is 10.3 N
    assert "4/4 done: T10p50N point 4 (x = " in captured.err      # the progress line: 1-based, mm
    assert [p["point"] for p in doc["points"]] == [1, 2, 3, 4]
    assert all(p["gate_coherence"] is None or 0 <= p["gate_coherence"] <= 1 for p in doc["points"])
    archive = SessionArchive.open(out)
    assert archive.metadata.simulated and archive.metadata.seed == 11 and archive.is_complete()
    for i, p in enumerate(doc["points"]):     # the keys carry the archived point's values
        rec = archive.point("T10p50N", i)
        assert p["retries"] == len(rec.attempts) - 1 and p["min_coherence"] == pytest.approx(rec.min_coherence)
        assert p["tension_N"] == pytest.approx(0.5 * (rec.tension_before_N + rec.tension_after_N))
    ids = archive.metadata.identities
    assert set(ids) == {"chirp_source", "amplifier", "vibrometer", "load_cell", "scan_stage", "daq"}

    # reprocess the archive's raw bursts: the same FRF as archived, and H2 differs from H1
    frf_file = tmp_path / "frf.npz"
    assert main(["reprocess", str(out), "--json", "--out", str(frf_file)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["kind"] == "archive" and len(rep["frfs"]) == 4
    saved = np.load(frf_file)
    stored = archive.point("T10p50N", 2).frf
    assert np.allclose(saved["H1"][2][1:], stored.H1[1:], rtol=1e-12, atol=0)
    assert main(["reprocess", str(out), "--estimator", "H2", "--averages", "2", "--out",
                 str(tmp_path / "frf.csv")]) == 0
    header = (tmp_path / "frf.csv").read_text().splitlines()[0]
    assert header.startswith("f_Hz,T10p50N_point_1_H2_re,T10p50N_point_1_H2_im,T10p50N_point_1_coherence")
    # the CSV and the npz written by reprocess are FRF sources in their own right
    from labstand.io.frf_source import read_frf_source

    again = read_frf_source(frf_file)
    assert again.kind == "npz" and again.sets[0].estimator == "H1"
    assert np.allclose(again.sets[0].H[2, 0, 1:], stored.H1[1:], rtol=1e-12, atol=0)
    assert again.sets[0].x_m == pytest.approx(load_session(session).plan.x_m)
    assert read_frf_source(tmp_path / "frf.csv").sets[0].n_responses == 4


@pytest.mark.skipif(not IMPACT.is_dir(), reason="real impact data not present")
def test_reprocess_real_impact_data_finds_its_peaks(capsys):
    assert main(["reprocess", str(IMPACT), "--band", "0", "5000", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "npy" and len(doc["frfs"]) == 1
    frf = doc["frfs"][0]
    assert frf["n_averages"] == 5 and frf["df_Hz"] == 1.0
    peaks = {p["frequency_Hz"]: p["coherence"] for p in frf["peaks"]}
    assert sorted(peaks) == [900.0, 2640.0, 3669.0, 3690.0, 4128.0, 4164.0, 4392.0]
    assert all(c >= 0.99 for c in peaks.values())
    # a Hann window smears the 3669/3690 pair into one peak: the option reaches the estimator
    assert main(["reprocess", str(IMPACT), "--band", "0", "5000", "--window", "hann", "--json"]) == 0
    hann = json.loads(capsys.readouterr().out)["frfs"][0]["peaks"]
    assert [p["frequency_Hz"] for p in hann] != sorted(peaks)


def test_run_errors_are_clear(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[session]\nrig = "nowhere.toml"\n')
    assert main(["run", str(bad)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "session.rig" in err and "rig file not found" in err
    assert main(["run"]) == 1
    assert "--resume" in capsys.readouterr().err


@needs_sim
def test_plan_option_prints_and_opens_nothing(tmp_path, capsys):
    assert main(["run", str(ROOT / "sessions" / "dry_run.toml"), "--plan"]) == 0
    text = capsys.readouterr().out
    assert "20 points x 1 tension block(s), 10 bursts per point" in text


def _kill_bench():
    import importlib.util

    if "kill_resume" not in sys.modules:   # registered first: its dataclasses look their module up
        spec = importlib.util.spec_from_file_location("kill_resume", ROOT / "bench" / "kill_resume.py")
        sys.modules["kill_resume"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules["kill_resume"])
    return sys.modules["kill_resume"]


def _wait_for_points(events: Path, n: int, proc: subprocess.Popen, deadline_s: float = 60.0) -> int:
    """Block until the journal lists ``n`` finished points (bounded); returns how many it lists."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        done = events.read_text().count('"point_done"') if events.exists() else 0
        if done >= n:
            return done
        try:
            proc.wait(timeout=0.02)   # returns at once if the run ended: then the journal is final
            return events.read_text().count('"point_done"') if events.exists() else 0
        except subprocess.TimeoutExpired:
            pass
    raise AssertionError(f"no {n} finished points in {events} within {deadline_s} s")


@needs_sim
@pytest.mark.skipif(os.name != "posix", reason="SIGKILL")
def test_kill_minus_9_mid_scan_then_resume(tmp_path):
    # enough points that the scan cannot end before the kill; the report step is not under test
    session = small_session(tmp_path, count=40, averages=3, record_s=2.0)
    out = tmp_path / "arch"
    # first a kill the instant the archive folder appears (issue 11, finding 12: killed before session.json
    # was written, the folder was a dead end); where it lands varies, every state must resume
    # (bench/kill_resume.py does 30 kills at random instants)
    bench = _kill_bench()
    proc = bench.start(session, out)
    bench.kill_when_folder_appears(proc, out)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL and bench.phase_of(out) != "before the archive folder"
    proc = subprocess.Popen([sys.executable, "-m", "labstand.cli", "run", str(session), "--resume", str(out),
                             "--quiet", "--no-report"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        seen = _wait_for_points(out / "events.jsonl", 3, proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, "the scan ended before it could be killed"
    archive = SessionArchive.open(out)            # opens after the kill
    done = sorted(archive.completed_points("T10p50N"))
    assert len(done) >= seen >= 3 and done == list(range(len(done))) and len(done) < 40
    assert archive.status == "unfinished"
    before = {i: archive.point("T10p50N", i).frf.H1.copy() for i in done}

    result = cli("run", "--resume", str(out), "--json", "--quiet", "--no-report")
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc["status"] == "complete" and len(doc["points"]) == 40 and doc["measured"] == 40 - len(done)
    archive = SessionArchive.open(out)
    assert archive.is_complete() and archive.status == "complete"
    for i, H1 in before.items():                  # finished points are never rewritten
        assert np.array_equal(archive.point("T10p50N", i).frf.H1, H1, equal_nan=True)
    events = archive.events()
    resume = [e for e in events if e["kind"] == "resume"]
    assert resume[-1]["previous_status"] == "unfinished"
    killed = [e for e in events if e["kind"] == "interruption"]
    assert [e["cause"] for e in killed][-1] == "killed"
    starts = [e for e in events if e["kind"] == "block_start"]
    assert starts[-1]["first_point"] == len(done) and starts[-1]["resumed"] is True


@needs_sim
def test_tension_sweep_sets_each_block_in_the_world(tmp_path):
    # the simulated world is the rig's tensioner (labstand.scan.TensionActuator)
    path = small_session(tmp_path, count=2, averages=2)
    path.write_text(path.read_text().replace("nominal_N = 10.5", "nominal_N = [6.9, 8.8, 10.5, 12.0]"))
    session = load_session(path)
    assert session.plan.tensions_N == PAPER_TENSIONS_N
    result = run_session(session, out=tmp_path / "sweep", progress=False)
    assert result.status == "complete" and len(result.points) == 8
    archive = SessionArchive.open(result.archive)
    assert archive.blocks() == ("T6p90N", "T8p80N", "T10p50N", "T12p00N")
    starts = [e for e in archive.events() if e["kind"] == "block_start"]
    assert [e["method"] for e in starts] == ["actuator"] * 4
    for block, tension in zip(archive.blocks(), PAPER_TENSIONS_N):
        readings = [0.5 * (a["tension_before_N"] + a["tension_after_N"]) for a in archive.point_summaries(block)]
        assert readings == pytest.approx([tension, tension], abs=0.1)
    # the first mode rises with the tension
    peaks = []
    for block in archive.blocks():
        frf = archive.point(block, 1).frf
        sel = (frf.f_Hz > 40) & (frf.f_Hz < 120)
        peaks.append(frf.f_Hz[sel][np.argmax(np.abs(frf.H1[sel]))])
    assert peaks == sorted(peaks) and peaks[-1] - peaks[0] > 5.0


@needs_sim
def test_instrument_fault_stops_at_0V_and_resume_after_the_fix(tmp_path, capsys):
    rig = tmp_path / "faulty_sim.toml"
    text = SIM_RIG.read_text()
    marker = "# timeout_at_call = 3       # the 3rd burst raises InstrumentTimeout"
    assert marker in text
    rig.write_text(text.replace(marker, "timeout_at_call = 7"))
    session = small_session(tmp_path, count=4, averages=2)
    session.write_text(session.read_text().replace(SIM_RIG.as_posix(), rig.as_posix()))
    out = tmp_path / "arch"
    assert main(["run", str(session), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"continue with: labstand run --resume {out}" in err and "labstand run: error:" in err
    archive = SessionArchive.open(out)
    stop = [e for e in archive.events() if e["kind"] == "interruption"]
    assert [e["cause"] for e in stop] == ["fault"] and stop[0]["error"] == "InstrumentTimeout"
    kept = archive.completed_points("T10p50N")
    assert 0 < len(kept) < 4 and archive.status == "interrupted"
    rig.write_text(text)                     # the instrument is fixed
    assert main(["run", "--resume", str(out), "--quiet", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "complete" and doc["measured"] == 4 - len(kept)
    resume = [e for e in SessionArchive.open(out).events() if e["kind"] == "resume"]
    assert resume[0]["previous_status"] == "interrupted" and resume[0]["rig_config_changed"] is True


@needs_sim
@pytest.mark.skipif(os.name != "posix", reason="SIGINT")
def test_ctrl_c_mid_scan_is_journalled_and_exits_130(tmp_path):
    # enough points that the scan cannot end before the signal arrives
    session = small_session(tmp_path, count=40, averages=3, record_s=2.0)
    out = tmp_path / "arch"
    proc = subprocess.Popen([sys.executable, "-m", "labstand.cli", "run", str(session), "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_points(out / "events.jsonl", 2, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert f"continue with: labstand run --resume {out}" in err
    archive = SessionArchive.open(out)
    assert archive.status == "interrupted" and 2 <= len(archive.completed_points("T10p50N")) < 40
    assert [e["cause"] for e in archive.events() if e["kind"] == "interruption"] == ["ctrl-c"]


@needs_sim
def test_same_session_and_seed_give_bit_identical_archives(tmp_path):
    path = small_session(tmp_path, count=2, averages=2)
    first = run_session(load_session(path), out=tmp_path / "a", progress=False)
    second = run_session(load_session(path), out=tmp_path / "b", progress=False)
    a, b = SessionArchive.open(first.archive), SessionArchive.open(second.archive)
    assert a.metadata.seed == b.metadata.seed == 11
    block = a.blocks()[0]
    for pa, pb in zip(a.points(block), b.points(block), strict=True):
        assert len(pa.attempts) == len(pb.attempts)
        for ta, tb in zip(pa.attempts, pb.attempts):
            for name in ("drive_command_V", "drive_monitor_V", "velocity_m_s"):
                assert np.array_equal(getattr(ta.bursts, name), getattr(tb.bursts, name)), name
            assert np.array_equal(ta.frf.H1, tb.frf.H1, equal_nan=True)  # H1 is NaN at 0 Hz
    path.write_text(path.read_text().replace("seed = 11", "seed = 12"))
    third = SessionArchive.open(run_session(load_session(path), out=tmp_path / "c", progress=False).archive)
    va = a.points(block)[0].attempts[0].bursts.velocity_m_s
    vc = third.points(block)[0].attempts[0].bursts.velocity_m_s
    assert va.shape == vc.shape and not np.array_equal(va, vc)


# --- issue 11, finding 13: every stop signal is Ctrl-C; nothing cuts the safe state, the journal or the hint


def _run_then_signal(tmp_path: Path, send) -> tuple[subprocess.Popen, str, Path]:
    session = small_session(tmp_path, count=40, averages=2, record_s=1.0)
    out = tmp_path / "arch"
    proc = subprocess.Popen([sys.executable, "-m", "labstand.cli", "run", str(session), "--out", str(out), "-v",
                             "--no-report"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_points(out / "events.jsonl", 1, proc)
        send(proc)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc, err, out


@needs_sim
@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_like_ctrl_c(tmp_path, name):
    proc, err, out = _run_then_signal(tmp_path, lambda p: p.send_signal(getattr(signal, name)))
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    # safe state first (logged at INFO), then the journal, then the hint
    assert "INFO labstand.rig.rig: safe state: drive at 0 V" in err
    assert f"interrupted by {name}" in err and f"continue with: labstand run --resume {out}" in err
    archive = SessionArchive.open(out)
    assert archive.status == "interrupted"
    assert [e["cause"] for e in archive.events() if e["kind"] == "interruption"] == [name.lower()]


@needs_sim
@pytest.mark.skipif(os.name != "posix", reason="SIGINT")
def test_ctrl_c_twice_within_a_millisecond_keeps_the_journal_and_the_resume_hint(tmp_path):
    def twice(p: subprocess.Popen) -> None:
        p.send_signal(signal.SIGINT)
        time.sleep(0.001)
        p.send_signal(signal.SIGINT)
        time.sleep(0.001)
        p.send_signal(signal.SIGINT)      # a third press while the drive is made safe changes nothing

    proc, err, out = _run_then_signal(tmp_path, twice)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"continue with: labstand run --resume {out}" in err
    archive = SessionArchive.open(out)
    assert archive.status == "interrupted"
    assert [e["cause"] for e in archive.events() if e["kind"] == "interruption"] == ["ctrl-c"]


@needs_sim
def test_ctrl_c_during_the_report_ends_cleanly(tmp_path, capsys, monkeypatch):
    import labstand.report as report

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "build_report", interrupted)
    session = small_session(tmp_path, count=1, averages=1, record_s=0.5)
    out = tmp_path / "arch"
    assert main(["run", str(session), "--out", str(out), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"interrupted while writing the report; the measurement is complete in {out}" in err
    assert f"labstand report {out}" in err
    assert SessionArchive.open(out).status == "complete"


@needs_sim
def test_dry_run_to_xarray_and_reprocess_in_the_gate_band(tmp_path, capsys):
    """The dry run in xarray selects by x and f; `reprocess --estimator H2` defaults to the gate band within the
    anti-alias low-pass and finds modes 1-3 (it used to list hundreds of peaks above 350 Hz and miss them)."""
    out = tmp_path / "dry"
    assert main(["run", str(ROOT / "sessions" / "dry_run.toml"), "--out", str(out), "--no-report", "--quiet"]) == 0
    capsys.readouterr()
    ds = SessionArchive.open(out).to_xarray()
    near = ds.H1.sel(block="T10p50N").sel(x_m=0.084, f_Hz=72.3, method="nearest")
    assert float(near.x_m) == pytest.approx(0.083, abs=1e-3) and float(near.f_Hz) == pytest.approx(72.25)
    assert ds.status.sel(block="T10p50N", point=4).item() == "failed"    # point 4 (41.5 mm), 1-based
    assert main(["reprocess", str(out), "--estimator", "H2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["band_Hz"] == [50.0, 320.0]
    good = [f for f in doc["frfs"] if f["status"] != "failed"]
    for frf in good:
        peaks = [p["frequency_Hz"] for p in frf["peaks"]]
        assert all(50.0 <= p <= 320.0 for p in peaks)
    found = {round(p["frequency_Hz"]) for f in good for p in f["peaks"] if p["coherence"] > 0.9}
    assert {72, 220} <= {f + d for f in found for d in (-1, 0, 1)}
