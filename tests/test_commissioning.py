"""Commissioning on the simulated rig: ``labstand jog``, ``tare`` and ``burst`` run preflight first, open
only the roles they need, and move or energize nothing their command line does not say."""

from __future__ import annotations

import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from labstand.archive import SessionArchive
from labstand.cli import main
from labstand.rig import Rig, load_rig
from labstand.scan.burst import NotConfirmedError, commission_burst

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"
SESSION = """[session]
name = "commission"
rig = "{rig}"
seed = 3
[acquisition]
record_s = 1.0
averages = 3
[excitation]
f_start_Hz = 20.0
"""


@pytest.fixture
def rig(tmp_path) -> Path:
    path = tmp_path / "sim.toml"
    shutil.copy(SIM_RIG, path)
    return path


@pytest.fixture
def session(tmp_path, rig) -> Path:
    path = tmp_path / "commission.toml"
    path.write_text(SESSION.format(rig=rig.as_posix()), encoding="utf-8")
    return path


@pytest.fixture
def opened_roles(monkeypatch) -> list:
    """Records the roles every Rig.open asks for (None: all)."""
    calls: list = []
    original = Rig.open.__func__

    def spy(cls, rig, *, roles=None, **options):
        calls.append(None if roles is None else sorted(roles))
        return original(cls, rig, roles=roles, **options)

    monkeypatch.setattr(Rig, "open", classmethod(spy))
    return calls


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


def test_jog_moves_the_stage_only(rig, capsys, opened_roles):
    assert main(["jog", str(rig), "--to", "84", "--json"]) == 0
    doc = _json(capsys)
    assert doc["move"] == "to" and doc["x_m"] == pytest.approx(0.084, abs=1e-7)   # one microstep
    assert doc["limits_m"] == [0.004, 0.214] and doc["start_x_m"] == pytest.approx(0.1)
    assert main(["jog", str(rig), "--by", "-25.5", "--json"]) == 0
    assert _json(capsys)["x_m"] == pytest.approx(0.1 - 0.0255, abs=1e-7)
    assert main(["jog", str(rig), "--home", "--json"]) == 0
    doc = _json(capsys)
    assert doc["target_x_m"] is None and doc["x_m"] == pytest.approx(0.0)          # x_at_zero_m
    assert opened_roles == [["scan_stage"]] * 3


def test_jog_outside_the_travel_moves_nothing(rig, capsys, opened_roles):
    assert main(["jog", str(rig), "--to", "250"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "outside the stage limits [4.000, 214.000] mm; nothing was moved" in err[0]
    assert main(["jog", str(rig), "--to", "84", "--by", "1"]) == 2       # one move at a time


def test_a_failed_preflight_stops_before_anything_is_opened(tmp_path, capsys, opened_roles):
    text = SIM_RIG.read_text()
    start, end = text.index("[load_cell]"), text.index("[scan_stage]")
    real_cell = ('[load_cell]\nbackend = "omega_iseries"\n[load_cell.serial]\nport = "/dev/ttyLABSTAND_NONE"\n'
                 '[load_cell.calibration]\nnewtons_per_unit = 4.4482216\n\n')
    rig = tmp_path / "mixed.toml"
    rig.write_text(text[:start] + real_cell + text[end:])
    for argv in (["jog", str(rig), "--home"], ["tare", str(rig)], ["burst", str(rig), "--yes"]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "preflight failed, nothing was moved or energized: load_cell (omega_iseries)" in err
    assert opened_roles == []


def test_tare_zeroes_the_load_cell_and_writes_the_zero_keeping_the_file(rig, capsys, opened_roles):
    before = rig.read_bytes()
    assert main(["tare", str(rig), "--readings", "5", "--json"]) == 0
    doc = _json(capsys)
    # the simulated strip carries 10.3 N (sim.toml) read with 0.02 N noise and 0.001-unit resolution
    assert doc["before_mean_N"] == pytest.approx(10.3, abs=0.05)
    assert abs(doc["after_mean_N"]) < 0.05 and doc["written"] is False
    assert doc["zero_units"] == pytest.approx(10.3 / 4.4482216, abs=0.02)
    assert rig.read_bytes() == before                                   # nothing written without --write
    assert main(["tare", str(rig), "--readings", "3", "--write", "--json"]) == 0
    doc = _json(capsys)
    assert doc["written"] is True
    config = load_rig(rig)
    assert config.roles["load_cell"].settings["calibration"]["zero_units"] == pytest.approx(doc["zero_units"])
    old, new = before.decode().splitlines(), rig.read_text().splitlines()
    changed = [(a, b) for a, b in zip(old, new) if a != b]
    assert len(old) == len(new) and len(changed) == 1 and changed[0][1].startswith("zero_units = ")
    assert opened_roles == [["load_cell"], ["load_cell"]]


def test_burst_measures_the_whole_chain_and_archives_one_point(rig, session, tmp_path, capsys):
    out = tmp_path / "burst"
    assert main(["burst", str(rig), "--session", str(session), "--x-mm", "84", "--yes", "--out", str(out),
                 "--json"]) == 0
    doc = _json(capsys)
    assert {"monitor_ok", "overrange", "clipped", "peak_velocity_m_s", "png", "archive"} <= set(doc)
    assert doc["monitor_ok"] is True and doc["overrange"] is False and doc["clipped"] == []
    assert doc["status"] == "ok" and doc["x_m"] == pytest.approx(0.084)
    assert doc["peak_bimorph_V"] == pytest.approx(25.0, rel=1e-6)        # 0.5 V x 50
    assert Path(doc["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    archive = SessionArchive.open(doc["archive"])
    assert archive.status == "complete" and archive.plan.x_m == (pytest.approx(0.084),)
    point = archive.point(archive.blocks()[0], 0)
    bursts = point.attempts[0].bursts
    assert bursts.velocity_m_s.shape == (3, 2048)                         # the raw bursts are kept
    assert doc["peak_velocity_m_s"] == pytest.approx(float(np.max(np.abs(bursts.velocity_m_s))))
    # the first mode of the simulated strip at 10.3 N (72 Hz at 10.5 N) is the highest peak below 100 Hz
    sel = (point.frf.f_Hz > 40) & (point.frf.f_Hz < 100)
    assert 68.0 < point.frf.f_Hz[sel][np.argmax(np.abs(point.frf.H1[sel]))] < 74.0
    levels = {lv["channel"]: lv for lv in doc["levels"]}
    assert levels["drive_monitor"]["peak"] == pytest.approx(0.25, rel=0.01) and levels["drive_monitor"]["full_scale"] == 1.0
    # the archive is an ordinary one: the other commands read it
    assert main(["reprocess", doc["archive"], "--json"]) == 0
    assert _json(capsys)["frfs"][0]["point"] == 1


def test_burst_reports_over_range_and_clipping(tmp_path, capsys):
    rig = tmp_path / "overrange.toml"
    rig.write_text(SIM_RIG.read_text().replace("# overrange_at_move = 7 ", "overrange_at_move = 1 ")
                   .replace("# overrange_bursts = 1 ", "overrange_bursts = 20 "))
    assert main(["burst", str(rig), "--x-mm", "120", "--averages", "2", "--yes", "--out", str(tmp_path / "b"),
                 "--json"]) == 0
    doc = _json(capsys)
    assert doc["overrange"] is True and doc["status"] == "failed" and "over-range" in doc["reason"]
    assert "velocity" in doc["clipped"]


def test_burst_over_the_budget_or_unconfirmed_energizes_nothing(rig, session, tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["burst", str(rig), "--amplitude", "2", "--yes", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exceeds the chirp source's limit" in err[-1] and not out.exists()
    # no terminal to ask on and no --yes: refused before anything moves
    assert main(["burst", str(rig), "--x-mm", "84", "--out", str(out)]) == 1
    assert "--yes" in capsys.readouterr().err and not out.exists()
    asked: list[str] = []

    def say_no(text: str) -> bool:
        asked.append(text)
        return False

    with pytest.raises(NotConfirmedError):
        commission_burst(rig, x_m=0.084, out=out, confirm=say_no)
    assert not out.exists()
    assert "25 V at the bimorph" in asked[0] and "the stage moves from 100.0 mm" in asked[0]


@pytest.mark.parametrize("answer, code", [("y\n", 0), ("\n", 1)])
def test_burst_asks_on_the_terminal_and_keeps_stdout_for_the_result(rig, session, tmp_path, monkeypatch,
                                                                    capsys, answer, code):
    class Keyboard(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stdin", Keyboard(answer))
    out = tmp_path / "b"
    assert main(["burst", str(rig), "--session", str(session), "--averages", "2", "--out", str(out),
                 "--json"]) == code
    captured = capsys.readouterr()
    assert "about to energize: 2 burst(s) of 0.5 V peak" in captured.err and "(the stage does not move)" in captured.err
    document = json.loads(captured.out)             # the question never reaches stdout
    assert out.exists() == (code == 0)
    assert ("archive" in document) if code == 0 else (document["error"]["type"] == "NotConfirmedError")
