"""Preflight and the `labstand resources` / `labstand preflight` commands."""

import json
from pathlib import Path

import pytest

from fakes.bench import FakeBench
from labstand.cli import main
from labstand.errors import ConfigError
from labstand.cli.rig import format_table
from labstand.rig import preflight

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "sessions" / "rigs" / "lab.toml"
ALT = ROOT / "tests" / "conformance" / "alt_rig.toml"


def test_preflight_lab_rig_on_fakes_reads_state_and_moves_nothing():
    bench = FakeBench()
    entries = {e.role: e for e in preflight(LAB, backends=bench.backends())}
    assert all(e.ok for e in entries.values()), [e.error for e in entries.values()]
    assert entries["scan_stage"].state["x_m"] == 0.0 and entries["scan_stage"].resource == "/dev/ttyUSB2"
    assert entries["load_cell"].state["tension_N"] == pytest.approx(105.0 * 4.4482216)
    assert entries["vibrometer"].state["range_m_s_per_V"] == pytest.approx(0.125)
    assert entries["daq"].identity.startswith("National Instruments USB-6361")
    assert not any(line.startswith(("/1 1 move", "/1 1 home")) for line in bench.zaber.lines)
    assert bench.ni.calls == []  # no task, so nothing driven
    assert all(dev.closed for dev in (bench.zaber, bench.ofv3001, bench.omega))


def test_one_failing_instrument_does_not_stop_the_others():
    bench = FakeBench()
    bench.dpm3.kind = "mute"  # never answers
    entries = {e.role: e for e in preflight(ALT, backends=bench.backends())}
    assert not entries["load_cell"].ok and "InstrumentTimeout" in entries["load_cell"].error
    assert "*1B1" in entries["load_cell"].error and entries["load_cell"].identity is None
    assert all(e.ok for r, e in entries.items() if r != "load_cell")
    assert entries["chirp_source"].state["output_on"] is False
    table = format_table(list(entries.values()))
    assert "FAIL" in table and "load_cell" in table


@pytest.mark.parametrize("rig", [LAB, ALT], ids=["lab", "alt"])
def test_preflight_sends_only_queries(rig):
    # Every line any instrument received is a read: no move, home, range set, output or task.
    bench = FakeBench()
    assert all(e.ok for e in preflight(rig, backends=bench.backends()))
    reads = {
        "generator": lambda line: line.endswith("?"),
        "zaber": lambda line: line.split(":")[0].split()[-2] == "get",
        "ofv3001": lambda line: line in ("VELO?", "OVR"),
        "ofv5000": lambda line: line.startswith(("Get,", "GetDevInfo,")),
        "omega": lambda line: line == "*X01",
        "dpm3": lambda line: line in ("*1A1", "*1B1"),  # A1 selects command mode, it outputs nothing
    }
    sent = {name: getattr(bench, name).lines for name in reads}
    assert sum(len(lines) for lines in sent.values()) >= 6
    for name, is_read in reads.items():
        assert all(is_read(line) for line in sent[name]), (name, sent[name])
    assert bench.ni.calls == [] and bench.drive_level_V() == 0.0


def test_preflight_invalid_rig_connects_nothing(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text('[daq]\nbackend = "nidaq"\ndevice = 3\n')
    with pytest.raises(ConfigError, match="daq.device"):
        preflight(p)


BIMORPH = '[bimorph]\nrated_voltage_V = 60.0\ncapacitance_F = 1e-7\n\n'


def test_cli_preflight_json_over_real_serial_loopback(tmp_path, capsys):
    # loop:// echoes our own command back: a real pyserial port, and a garbled reply for the Zaber driver.
    # A URL handler is not a device: the rig file must say allow_url = true.
    p = tmp_path / "rig.toml"
    p.write_text(BIMORPH + '[amplifier]\nbackend = "trek50_750"\n\n[scan_stage]\nbackend = "zaber"\n'
                 'microstep_m = 1e-6\nx_min_m = 0.0\nx_max_m = 0.2\n[scan_stage.serial]\nport = "loop://"\n'
                 'allow_url = true\ntimeout_s = 0.05\n')
    rc = main(["preflight", str(p), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "labstand.preflight/1" and doc["ok"] is False
    out = doc["entries"]
    assert rc == 1
    assert [e["role"] for e in out] == ["amplifier", "scan_stage"]
    assert set(out[0]) == {"role", "driver", "resource", "ok", "identity", "state", "error"}
    assert out[0]["ok"] and out[0]["state"]["gain"] == 50.0
    assert not out[1]["ok"] and out[1]["resource"] == "loop://" and "/1 get deviceid" in out[1]["error"]


def test_cli_preflight_table(tmp_path, capsys):
    p = tmp_path / "rig.toml"
    p.write_text(BIMORPH + '[amplifier]\nbackend = "trek50_750"\n')
    assert main(["preflight", str(p)]) == 0
    out = capsys.readouterr().out
    assert "amplifier" in out and "Trek 50/750" in out and "ok" in out


def test_cli_preflight_bad_file_is_an_error_not_a_traceback(tmp_path, capsys):
    p = tmp_path / "rig.toml"
    p.write_text('[daq]\nbackend = "nidaq"\nrate = 1\n')
    assert main(["preflight", str(p)]) == 1
    assert "daq.rate" in capsys.readouterr().err


def test_cli_resources_json(capsys):
    assert main(["resources", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"labstand_version", "schema", "visa", "visa_error", "serial"}
    assert isinstance(out["serial"], list)
    if not out["visa"]:
        assert out["visa_error"] is None or "VISA" in out["visa_error"]


def test_cli_resources_with_pyvisa_sim(capsys):
    yaml = ROOT / "tests" / "fakes" / "keysight33500b.yaml"
    assert main(["resources", "--visa-library", f"{yaml}@sim"]) == 0
    assert "USB0::0x0957::0x2807::MY52800000::0::INSTR" in capsys.readouterr().out  # pyvisa normalizes
