"""``labstand run SESSION --plan`` checks everything that needs no hardware, and opens nothing.

The lab rig (sessions/rigs/lab.toml) names serial ports and an NI device that this machine does not
have: had --plan opened anything, it would fail with a transport error, not with the limit it names.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from labstand.cli import main
from labstand.errors import ConfigError
from labstand.rig import backends_for_role, load_rig
from labstand.rig.rig import Rig

ROOT = Path(__file__).resolve().parents[1]
RIGS = ROOT / "sessions" / "rigs"


def _session(tmp_path: Path, rig: Path, extra: str = "", name: str = "s") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'[session]\nname = "{name}"\nrig = "{rig.as_posix()}"\n{extra}\n', encoding="utf-8")
    return path


@pytest.fixture
def nothing_opens(monkeypatch):
    """Any attempt to open a rig fails the test."""
    def refuse(*args, **kwargs):
        raise AssertionError("run --plan opened the rig")
    monkeypatch.setattr(Rig, "open", classmethod(refuse))


@pytest.mark.parametrize("rig", ["sim.toml", "lab.toml"])
def test_plan_of_a_good_session_passes_every_check(tmp_path, capsys, nothing_opens, rig):
    session = _session(tmp_path, RIGS / rig)
    assert main(["run", str(session), "--plan", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True and doc["schema"] == "labstand.run.plan/1"
    status = {c["name"]: c["status"] for c in doc["checks"]}
    # both rigs: the budget comes from the amplifier itself (configuration only / simulated), the travel
    # from the stage (simulated) or its rig-file limits (Zaber)
    for name in ("rig file and backends", "voltage and current budget", "stage travel", "chirp source limit",
                 "drive monitor range", "load-cell capacity", "archive size"):
        assert status[name] == "ok", (name, doc["checks"])


@pytest.mark.parametrize("rig", ["sim.toml", "lab.toml"])
def test_a_drive_over_the_budget_exits_non_zero_with_one_line(tmp_path, capsys, nothing_opens, rig):
    # 2 V x 50 = 100 V at a 60 V bimorph; the simulated source (limit 1 V) refuses it first
    session = _session(tmp_path, RIGS / rig, "[excitation]\namplitude_V = 2.0")
    assert main(["run", str(session), "--plan"]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "plan check failed" in err[0] and "Traceback" not in captured.err
    assert "chirp source limit" in err[0] and "exceeds the chirp source's limit 1 V" in err[0]
    budget_line = next(line for line in captured.out.splitlines() if "voltage and current budget" in line)
    assert "FAILED" in budget_line and "100 V exceeds the bimorph rated voltage 60 V" in budget_line


def test_the_budget_alone_stops_a_drive_within_the_source_limit(tmp_path, capsys, nothing_opens):
    rig = tmp_path / "rig.toml"
    rig.write_text((RIGS / "lab.toml").read_text().replace("rated_voltage_V = 60.0", "rated_voltage_V = 20.0"))
    session = _session(tmp_path, rig)            # 0.5 V x 50 = 25 V > 20 V
    assert main(["run", str(session), "--plan", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["error"]["type"] == "SafetyLimitError"
    assert "voltage and current budget" in doc["error"]["message"] and "20 V" in doc["error"]["message"]


@pytest.mark.parametrize("rig", ["sim.toml", "lab.toml"])
def test_a_point_outside_the_stage_travel_exits_non_zero(tmp_path, capsys, nothing_opens, rig):
    session = _session(tmp_path, RIGS / rig, "[points]\nx_m = [0.1, 0.5]")
    assert main(["run", str(session), "--plan"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stage travel" in err[0] and "500.00 mm" in err[0] and "214.00" in err[0]


def test_a_monitor_that_would_clip_and_a_tension_beyond_the_load_cell_are_caught(tmp_path, capsys, nothing_opens):
    rig = tmp_path / "rig.toml"
    text = (RIGS / "sim.toml").read_text()
    rig.write_text(text.replace("monitor_range_V = 1.0", "monitor_range_V = 0.2")
                   .replace("capacity_N = 333.6", "capacity_N = 10.0"))
    assert main(["run", str(_session(tmp_path, rig)), "--plan"]) == 1
    captured = capsys.readouterr()
    lines = {line.split("  ")[1].strip(): line for line in captured.out.splitlines()
             if line.startswith("  ") and "FAILED" in line}
    assert "0.25 V" in lines["drive monitor range"] and "10.5 N exceeds" in lines["load-cell capacity"]


def test_a_rig_without_every_role_fails_the_plan(tmp_path, capsys, nothing_opens):
    rig = tmp_path / "rig.toml"
    text = (RIGS / "sim.toml").read_text()
    rig.write_text(text[:text.index("[load_cell]")] + text[text.index("[scan_stage]"):])
    assert main(["run", str(_session(tmp_path, rig)), "--plan"]) == 1
    assert "[load_cell]" in capsys.readouterr().err


def test_an_unknown_backend_offers_only_backends_of_that_role(tmp_path):
    assert backends_for_role("amplifier") == ["sim", "trek50_750"]
    rig = tmp_path / "rig.toml"
    rig.write_text('[amplifier]\nbackend = "trek"\n')
    with pytest.raises(ConfigError) as info:
        load_rig(rig)
    message = str(info.value)
    assert "amplifier.backend" in message and "sim, trek50_750" in message
    assert "zaber" not in message and "dpm3" not in message
