"""Closed-loop sessions end to end on the simulated rig: the acceptance session, Table 1's scale, the
watchdog's two stops (0 V, journalled reason), resume with the stored controller, the report."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from labstand.archive import SessionArchive
from labstand.cli import main
from labstand.scan import load_session, run_session
from labstand.scan.closed_loop import ControlLoopStopped
from labstand.sim.backends import factory as sim_factory
from labstand.sim.backends import world_of

ROOT = Path(__file__).resolve().parents[1]
PZT5H_RIG = ROOT / "sessions" / "rigs" / "sim_pzt5h.toml"


def run_json(*args: str, capsys) -> tuple[int, dict]:
    code = main(["run", *args, "--json", "--no-report", "--quiet"])
    return code, json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def acceptance(tmp_path_factory):
    """sessions/closed_loop.toml, run once through the command line (the figures the issue asks for)."""
    out = tmp_path_factory.mktemp("closed_loop") / "run"
    capture = {}
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):  # a module fixture has no capsys
        code = main(["run", str(ROOT / "sessions" / "closed_loop.toml"), "--json", "--no-report", "--quiet",
                     "--out", str(out)])
    capture["code"], capture["doc"], capture["out"] = code, json.loads(buffer.getvalue()), out
    return capture


def test_acceptance_session_damps_every_mode_as_predicted(acceptance):
    assert acceptance["code"] == 0
    doc = acceptance["doc"]
    control = doc["control"]
    assert doc["simulated"] is True and doc["status"] == "complete"
    assert control["stable"] is True
    assert 0.0 < control["peak_voltage_V"] <= 60.0          # within the bimorph's rating
    modes = control["modes"]
    assert [m["mode"] for m in modes] == [1, 2, 3]
    for m in modes:
        for key in ("frequency_Hz", "open_loop_damping_ratio", "predicted_damping_ratio", "measured_damping_ratio"):
            assert m[key] is not None and m[key] > 0
        # the chain-aware prediction holds within 10 % on the simulated rig, and the loop added damping
        assert abs(m["measured_damping_ratio"] - m["predicted_damping_ratio"]) <= 0.1 * m["predicted_damping_ratio"]
        assert m["measured_damping_ratio"] > 1.5 * m["measured_open_loop_damping_ratio"]
        assert m["measured_open_loop_damping_ratio"] == pytest.approx(m["open_loop_damping_ratio"], rel=0.1)
        # the same design evaluated without filter and delay (today's assumption) is reported with how far
        # its prediction is off, and so is today's continuous LQR
        for what in ("no_chain", "today"):
            assert m[f"{what}_prediction_error_rel"] == pytest.approx(
                (m[f"{what}_predicted_damping_ratio"] - m["measured_damping_ratio"]) / m["measured_damping_ratio"])
    # ignoring the chain gets this controller wrong by more than the 10 % the chain-aware prediction holds
    assert max(abs(m["no_chain_prediction_error_rel"]) for m in modes) > 0.1
    assert "Today's design" in control["verdict"]
    assert "is the one to run" in control["verdict"] or "best stable alternative" in control["verdict"]


def test_acceptance_archive_holds_samples_controller_and_frfs(acceptance):
    archive = SessionArchive.open(acceptance["out"])
    block = archive.blocks()[0]
    arrays, attrs = archive.controller(block)
    assert {"A", "B", "C", "K", "L"} <= set(arrays) and attrs["fs_Hz"] == 2000.0
    assert attrs["design"]["chosen"]["stable"] is True
    records = archive.loop_tests(block)
    assert len(records) == 8 and all(r.status == "complete" for r in records)
    ring = records[1]
    assert ring.test["controller_on"] and ring.runs[0].velocity_V.size == ring.runs[0].command_V.size
    assert ring.runs[0].closed[-1] and not ring.runs[0].closed[0]      # open during the burst, then on
    frf_off, frf_on = records[6].analysis["peaks"], records[7].analysis["peaks"]
    # the controller lowers the resonance peaks it damps (mode 1 and 2 by more than 6 dB)
    for mode in ("1", "2"):
        assert frf_on[mode]["magnitude_m_s_per_V"] < 0.5 * frf_off[mode]["magnitude_m_s_per_V"]
    kinds = [e["kind"] for e in archive.events()]
    assert kinds.count("control_test") == 8 and "control_design" in kinds and "watchdog" not in kinds


def write_session(tmp_path: Path, control: str, *, rig: Path = PZT5H_RIG, name: str = "cl.toml") -> Path:
    path = tmp_path / name
    path.write_text(f"""
[session]
name = "cl"
rig = "{rig.as_posix()}"
seed = 5
[tension]
nominal_N = 10.5
settle_s = 0.0
[control]
sensor_x_m = 0.1142
design_elements = 32
r = 1e-5
actuator_scale = 1383.0
{control}
""")
    return path


def rig_with(tmp_path: Path, extra: str) -> Path:
    text = PZT5H_RIG.read_text() + "\n" + extra + "\n"
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def keep_world(store: dict):
    """A sim backend that remembers its world (to look at the drive after the rig is closed)."""

    def factory(role, config, context):
        instrument = sim_factory(role, config, context)
        store["world"] = world_of(context)
        return instrument

    factory.schema = sim_factory.schema
    factory.is_labstand_sim = True
    return {"sim": factory}


def test_missed_deadline_stops_with_zero_volts_and_a_journalled_reason(tmp_path):
    rig = rig_with(tmp_path, "[daq.faults]\nlate_clock_at_sample = 300")
    session = load_session(write_session(tmp_path, 'controller = ["on"]\n[control.ring_down]\nmodes = [1]\n'
                                                   'record_s = 0.3', rig=rig))
    store: dict = {}
    with pytest.raises(ControlLoopStopped, match="deadline"):
        run_session(session, out=tmp_path / "run", backends=keep_world(store), progress=False)
    archive = SessionArchive.open(tmp_path / "run")
    (record,) = archive.loop_tests(archive.blocks()[0])
    assert record.status == "stopped" and record.stop["kind"] == "deadline" and record.stop["sample"] == 299
    events = archive.events()
    watchdog = [e for e in events if e["kind"] == "watchdog"]
    assert len(watchdog) == 1 and "late" in watchdog[0]["reason"]
    assert [e for e in events if e["kind"] == "interruption"][0]["cause"] == "fault"
    assert store["world"].drive_output_V == 0.0 and archive.status == "interrupted"


def test_over_limit_command_stops_with_zero_volts_and_a_journalled_reason(tmp_path):
    """The paper's w(0) = sin(3 pi x/L)/256 with a PZT-5H bimorph asks for hundreds of volts at once: the
    watchdog stops the loop at the 60 V rating (1.2 V at the amplifier input) before writing it."""
    session = load_session(write_session(tmp_path, 'controller = ["on"]\n[control.ring_down]\nmodes = []\n'
                                                   'initial_condition = true\nrecord_s = 0.3'))
    store: dict = {}
    with pytest.raises(ControlLoopStopped, match="limit"):
        run_session(session, out=tmp_path / "run", backends=keep_world(store), progress=False)
    archive = SessionArchive.open(tmp_path / "run")
    (record,) = archive.loop_tests(archive.blocks()[0])
    run = record.runs[0]
    assert record.stop["kind"] == "limit" and abs(run.command_V[-1]) > 1.2      # asked, never written
    assert np.all(np.abs(run.command_V[:-1]) <= 1.2)
    (event,) = [e for e in archive.events() if e["kind"] == "watchdog"]
    assert "exceeds the limit 1.2 V" in event["reason"]
    assert store["world"].drive_output_V == 0.0


def test_table1_actuator_has_no_authority(tmp_path, capsys):
    path = write_session(tmp_path, "actuator_scale = 1.0\n[control.ring_down]\nmodes = [1]\nrecord_s = 0.5",
                         rig=ROOT / "sessions" / "rigs" / "sim.toml")
    text = path.read_text().replace("actuator_scale = 1383.0\n", "")
    path.write_text(text)
    code, doc = run_json(str(path), "--out", str(tmp_path / "run"), capsys=capsys)
    assert code == 0
    (mode1,) = [m for m in doc["control"]["modes"] if m["mode"] == 1]
    # with the loop closed mode 1 decays as with it open: the damping moves by less than 5 %
    assert mode1["measured_damping_ratio"] == pytest.approx(mode1["measured_open_loop_damping_ratio"], rel=0.05)
    assert doc["control"]["peak_voltage_V"] < 0.5      # volts at the bimorph, for a 25 V burst


def test_resume_runs_the_rest_with_the_stored_controller(tmp_path):
    rig = rig_with(tmp_path, "[daq.faults]\ntimeout_at_call = 2")
    session = load_session(write_session(tmp_path, '[control.ring_down]\nmodes = [1]\nrecord_s = 0.3', rig=rig))
    with pytest.raises(Exception, match="scripted fault"):
        run_session(session, out=tmp_path / "run", progress=False)
    archive = SessionArchive.open(tmp_path / "run")
    block = archive.blocks()[0]
    assert archive.completed_tests(block) == {0}
    before = archive.controller(block)[0]["K"]
    rig.write_text(PZT5H_RIG.read_text())          # the fault is gone
    result = run_session(resume=tmp_path / "run", progress=False)
    assert result.status == "complete" and result.measured == 1
    archive = SessionArchive.open(tmp_path / "run")
    assert archive.completed_tests(block) == {0, 1}
    np.testing.assert_array_equal(archive.controller(block)[0]["K"], before)
    assert result.control["modes"][0]["measured_damping_ratio"] is not None


def test_report_of_a_closed_loop_session(acceptance, tmp_path):
    from labstand.report import build_report

    page = build_report(acceptance["out"], tmp_path / "report", workers=0)
    html = page.read_text()
    assert "Closed loop: the controller on the stand" in html and "prediction error" in html
    names = re.findall(r'data-name="([^"]+)"', html)
    assert sum("ringdown" in n for n in names) == 3 and any("closed_loop_frf" in n for n in names)
    assert len(re.findall(r'<figure data-name="[^"]+"><svg ', html)) >= 4
    assert "decay envelopes per mode" in html and "voltage at the bimorph" in html


def test_over_range_repeats_the_test_one_range_coarser_and_keeps_both(tmp_path):
    """The strip is 6.5x stronger than the design model thinks: the range chosen from the model over-ranges,
    the test is repeated one range coarser, and the first attempt's samples stay in the file."""
    rig = tmp_path / "strong.toml"
    rig.write_text(PZT5H_RIG.read_text().replace("actuator_scale = 1383.0", "actuator_scale = 9000.0"))
    session = load_session(write_session(tmp_path, 'controller = ["off"]\n[control.ring_down]\nmodes = [2]\n'
                                                   'record_s = 0.2', rig=rig))
    result = run_session(session, out=tmp_path / "run", progress=False)
    assert result.status == "complete"
    (record,) = SessionArchive.open(tmp_path / "run").loop_tests("T10p50N")
    assert [r.attempt for r in record.runs] == [0, 1] and record.analysis["attempts"] == 2
    first, second = record.runs
    assert second.vibrometer_range_m_s_per_V > first.vibrometer_range_m_s_per_V
    assert record.vibrometer_range_m_s_per_V == second.vibrometer_range_m_s_per_V
    assert record.final_runs == (second,) and np.abs(first.velocity_V).max() >= 9.99


def test_closed_loop_files_are_journalled_and_a_damaged_one_is_caught(acceptance, tmp_path):
    """Issue 11's integrity check covers the closed-loop files too: the controller a resume would run on
    the stand is refused when its bytes changed, a damaged test is skipped and named by the report."""
    from labstand.errors import DataFormatError
    from labstand.report import build_report

    copy = tmp_path / "copy"
    shutil.copytree(acceptance["out"], copy)
    events = [json.loads(line) for line in (copy / "events.jsonl").read_text().splitlines()]
    journalled = {e["file"]: e["sha256"] for e in events if e["kind"] in ("control_design", "control_test")}
    assert any(f.endswith("controller.h5") for f in journalled) and any("test_" in f for f in journalled)
    for relative, digest in journalled.items():
        assert hashlib.sha256((copy / relative).read_bytes()).hexdigest() == digest
    block = SessionArchive.open(copy).blocks()[0]
    n_tests = len(SessionArchive.open(copy).loop_tests(block))

    def flip(path: Path) -> None:
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))

    test_file = copy / "control" / block / "test_000.h5"
    flip(test_file)
    archive = SessionArchive.open(copy)
    assert len(archive.loop_tests(block)) == n_tests - 1
    assert [d.path for d in archive.damaged_loop_tests()] == [test_file]
    text = build_report(copy, tmp_path / "report", workers=0, fit_model=False).read_text()
    assert f"{block}: damaged test files, left out below: {test_file}: damaged: its SHA-256" in text
    with pytest.raises(DataFormatError, match=r"test_000\.h5: damaged.*mv .*test_000\.h5"):
        SessionArchive.resume(copy)
    test_file.rename(test_file.with_suffix(".h5.damaged"))
    flip(copy / "control" / block / "controller.h5")
    with pytest.raises(DataFormatError, match=r"controller\.h5: damaged: its SHA-256"):
        SessionArchive.open(copy).controller(block)
    with pytest.raises(DataFormatError, match=r"controller\.h5: damaged.*resuming would run"):
        SessionArchive.resume(copy)
